"""The authenticated UDP command link: START, STOP, STATUS, RESET-LEARNING.

Every datagram, both ways, is one frame signed with HMAC-SHA256 under the shared fleet
key (wire format, counter and replay rules: ``docs/link-protocol.md``)::

    "KL" | 0x02 | kind "Q"/"R" | n | sender | session (u64 BE) | counter (u64 BE) | JSON body | tag

Link protocol 2: a robot draws a random session at every start and hands it out in the reply
to a hello (a request with session 0); a request must carry the current session and a counter
above the last one accepted from its sender in that session, so a captured datagram is dead
after a restart without anything kept on disk, and a full sender table starts a new session
instead of shutting anyone out.  A reply echoes the request's sender and counter, which is how
the client matches it.  START, STOP and RESET-LEARNING name the one robot they are for (``to``);
only STATUS may go to ``"*"``, and the client names an unnamed robot by its hello's reply.

:class:`LinkServer` sits in the tick loop: a non-blocking socket and a bounded
:meth:`LinkServer.poll`.  Whatever arrives is dropped and counted by reason, never
raised.  :class:`LinkClient` is the tools' side; :func:`default_sender` and
:func:`default_counter_file` are the sender id and counter file the tools use by default.
"""

from kobot_agent.link.client import LinkClient, default_counter_file, default_sender
from kobot_agent.link.server import Handler, LinkServer
from kobot_agent.link.wire import (
    COMMANDS,
    DEFAULT_PORT,
    HELLO,
    KIND_REPLY,
    KIND_REQUEST,
    MAX_COUNTER,
    MAX_DATAGRAM,
    REJECT_REASONS,
    SENDER_RE,
    STATE_CHANGING,
    VERSION,
    CounterError,
    Frame,
    FrameError,
    KeyFileError,
    LinkError,
    LinkStateError,
    LinkTimeout,
    Target,
    decode_frame,
    encode_frame,
    load_key,
)

__all__ = [
    "COMMANDS",
    "DEFAULT_PORT",
    "HELLO",
    "KIND_REPLY",
    "KIND_REQUEST",
    "MAX_COUNTER",
    "MAX_DATAGRAM",
    "REJECT_REASONS",
    "SENDER_RE",
    "STATE_CHANGING",
    "VERSION",
    "CounterError",
    "Frame",
    "FrameError",
    "Handler",
    "KeyFileError",
    "LinkClient",
    "LinkError",
    "LinkServer",
    "LinkStateError",
    "LinkTimeout",
    "Target",
    "decode_frame",
    "default_counter_file",
    "default_sender",
    "encode_frame",
    "load_key",
]
