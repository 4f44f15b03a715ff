"""Error types. Every message names the offending field, quantity or file.

:class:`VscRobotError` is the base of every error this package raises on purpose (the shape of
dm_control's ``PhysicsError``): the command line prints any of them as one line and exits 2.
The subclasses keep their historical built-in bases (``ValueError``, ``RuntimeError``,
``OSError``), so existing ``except`` clauses still catch them.
"""


class VscRobotError(Exception):
    """Base of the package's errors: the message is one line a user can act on."""


class ScenarioError(VscRobotError, ValueError):
    """A scenario file, override or CLI flag is invalid (names the field and allowed range)."""


class DesignError(VscRobotError, ValueError):
    """A controller design is infeasible (e.g. I - N is not an M-matrix)."""


class SimulationDiverged(VscRobotError, RuntimeError):
    """A closed-loop simulation left its sane range; the message gives time and reason."""


class ControllerError(VscRobotError, RuntimeError):
    """A controller broke the protocol (e.g. returned a torque of the wrong shape or a non-finite one)."""


class InputError(VscRobotError, ValueError):
    """A file given as input (a run's trajectory, a sweep's summary) is unreadable or not what it should be."""


class OutputError(VscRobotError, OSError):
    """An output directory cannot be written (not a directory, not writable, disk full, in use by another
    process, or holding files vsc-robot did not write); the message names the path and the cause."""


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised like SIGINT's KeyboardInterrupt so that the same clean-up runs (exit 143)."""


class WallTimeout(ControllerError):
    """A run went past its wall-clock budget (``--wall-timeout``) and its process was stopped; nothing of it
    was written."""
