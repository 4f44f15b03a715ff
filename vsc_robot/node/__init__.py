"""The controller as a real node: its own process, a real transport, a wire protocol any language can speak.

* :mod:`~vsc_robot.node.protocol` -- the fixed little-endian records (``docs/node_protocol.md``).
* :mod:`~vsc_robot.node.channel` -- the transport interface; ZeroMQ (``tcp://``, ``ipc://``) and plain
  length-prefixed sockets (``rawtcp://``, ``unix://``).
* :mod:`~vsc_robot.node.server` -- ``vsc-robot node SCENARIO --bind ADDRESS``: serves a controller.
* :mod:`~vsc_robot.node.client` -- :class:`NodeController`, the loop's controller that forwards each step
  to a node (lockstep or real-time); ``vsc-robot run SCENARIO --node ADDRESS``.
"""

from vsc_robot.node.client import (DEFAULT_MAX_MISSES, DEFAULT_WATCHDOG_S, NodeController, NodeError,  # noqa: F401
                                   write_node_run)
from vsc_robot.node.protocol import scenario_hash  # noqa: F401
from vsc_robot.node.server import NodeServer  # noqa: F401
