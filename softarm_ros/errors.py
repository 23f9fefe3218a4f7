"""The package's typed errors, in one place, so a caller can catch exactly what went wrong."""

from __future__ import annotations


class SoftarmError(Exception):
    """Base of every error this package raises on purpose."""


class ConfigError(SoftarmError, ValueError):
    """A parameter file, ``--set`` item or scenario is malformed; the message names the key and range."""


class ScenarioError(ConfigError):
    """A scenario file is malformed (unknown key, missing section, bad value)."""


class SolverError(SoftarmError, RuntimeError):
    """The rod solver could not produce a trustworthy state; never returned as NaN."""


class ConvergenceError(SolverError):
    """Shooting did not converge to tolerance within the retry budget."""


class ConditioningError(ConvergenceError):
    """Shooting cannot resolve exp(lambda L) in double precision for these parameters and time step."""


class ValidityError(SolverError):
    """A solution left the model's range of validity (stretch v3 <= 0: the rod passes through itself)."""


class ContractError(SoftarmError):
    """The topic contract in ``msg_defs/`` is malformed or a topic is not in it."""


class HilError(SoftarmError):
    """Hardware in the loop: something between the bridge and the pressure regulators went wrong."""


class ProtocolError(HilError, ValueError):
    """A regulator line does not follow the protocol (framing, version, syntax, field count)."""


class ChecksumError(ProtocolError):
    """A regulator line's CRC does not match its body (a corrupted line)."""


class DeviceError(HilError):
    """The regulator answered with an error reply (``ERR code``) or an exception response."""


class LinkError(HilError, OSError):
    """The link to the regulators is lost or cannot be opened (port gone, connection refused)."""


class LinkTimeout(LinkError):
    """The regulators did not answer a request within the reply timeout."""


class BagError(SoftarmError):
    """A recording (MCAP file) cannot be written, read, repaired or replayed."""


class BagWriteError(BagError):
    """Writing a recording failed (unwritable path, full disk...); the message names the file and the reason."""


class BagReadError(BagError):
    """A recording is not a readable MCAP file, or holds something this package cannot interpret."""


class MessageDefinitionError(BagError):
    """A message type is unknown (no .msg definition found) or a message does not fit its definition."""


class OutputWriteError(SoftarmError, OSError):
    """An output file (a run's CSV table) cannot be written; the message names the file and the reason."""


class CompareError(SoftarmError):
    """A recording cannot be re-simulated (topics or parameters missing, the model failed)."""


class CalibrationError(SoftarmError, ValueError):
    """Calibration data or a ``--fit`` key is unusable (missing columns, NaN rows, too few points...)."""
