"""The project's own error hierarchy: adapters translate outside errors into these at the boundary."""


class IpecdError(Exception):
    """Base of every error ipecd raises on purpose."""


class ConfigError(IpecdError):
    """A configuration or scenario file is wrong; the message names the key, the value and what was expected."""


class ProtocolError(IpecdError):
    """A CAN frame does not follow protocol v1. `kind` is a short stable name used as a counter key."""

    kind = "protocol"


class BusError(IpecdError):
    """The CAN bus could not be opened, or failed while in use."""
