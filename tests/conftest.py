"""Test-session set-up shared by every test module.

A shell that starts pytest in the background (``pytest &`` in a script, some CI runners) starts it with SIGINT
ignored, and an ignored signal stays ignored in every child process: the tests that press Ctrl-C on a
``vsc-robot`` subprocess would then test the shell, not the tool. Python's own handler here makes the children
start with the default disposition, so they install their KeyboardInterrupt handler as in a terminal.
"""

from __future__ import annotations

import signal

if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)
