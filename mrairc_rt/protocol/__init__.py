"""The daemon's ZeroMQ protocol, sans-I/O (see docs/protocol.md): the request/reply codec, command specs and
state rules, the telemetry layout, sequence-gap accounting. ``from mrairc_rt import protocol as proto`` gives
all of it."""

from mrairc_rt.protocol.codec import *  # noqa: F401,F403
from mrairc_rt.protocol.codec import _tname  # noqa: F401
from mrairc_rt.protocol.commands import *  # noqa: F401,F403
from mrairc_rt.protocol.seq import SeqTracker  # noqa: F401
from mrairc_rt.protocol.telemetry import *  # noqa: F401,F403
