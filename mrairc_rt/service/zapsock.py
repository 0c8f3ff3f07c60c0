"""The ZAP socket (ZeroMQ's authentication protocol, RFC 27) in the loop thread: a REP socket bound on
``inproc://zeromq.zap.01`` in the daemon's own context, answered in spare time (``service/spare.py``) by the
sans-I/O decision of ``service/auth.py``. No thread of ours: a CURVE handshake waits in ZeroMQ's I/O thread
for the answer, about one tick (the crypto itself runs there too, off the loop's CPU).

It must be bound before the CURVE sockets are (``curve_server`` below): libzmq accepts every CURVE client
when no ZAP handler is bound.
"""

from __future__ import annotations

import zmq

from mrairc_rt.service.auth import MAX_ZAP_FRAMES, ZAP_DOMAIN, ZAP_ENDPOINT, Zap


def curve_server(sock: zmq.Socket, secret_key: str, domain: str = ZAP_DOMAIN) -> None:
    """Make ``sock`` a CURVE server with the daemon's secret key (before it binds); handshakes go to ZAP in
    ``domain``."""
    sock.setsockopt(zmq.CURVE_SERVER, 1)
    sock.setsockopt(zmq.CURVE_SECRETKEY, secret_key.encode("ascii"))
    sock.setsockopt(zmq.ZAP_DOMAIN, domain.encode("ascii"))


class ZapSocket:
    def __init__(self, ctx: zmq.Context, zap: Zap) -> None:
        s = ctx.socket(zmq.REP)
        s.setsockopt(zmq.LINGER, 0)
        s.bind(ZAP_ENDPOINT)
        self.sock = s
        self.zap = zap
        self.answered = 0
        self._unsent: list[bytes] | None = None
        self._events = s.getsockopt

    def pending(self) -> bool:
        """A handshake is waiting for its answer (one ZMQ_EVENTS call)."""
        return self._unsent is not None or bool(self._events(zmq.EVENTS) & zmq.POLLIN)

    def step(self) -> bool:
        """Answer one ZAP request, if there is one; bounded: at most MAX_ZAP_FRAMES frames are kept (a request is
        of ZeroMQ's own making, 7 frames for CURVE), the rest of a longer one is dropped. False when none."""
        s = self.sock
        if self._unsent is not None:  # a REP socket must send its reply before it can receive again
            return self._send(self._unsent)
        try:
            frames = [s.recv(zmq.NOBLOCK)]
        except zmq.Again:
            return False
        while s.getsockopt(zmq.RCVMORE):
            f = s.recv(zmq.NOBLOCK)
            if len(frames) <= MAX_ZAP_FRAMES:
                frames.append(f)
        self.answered += 1
        return self._send(self.zap.answer(frames))

    def _send(self, reply: list[bytes]) -> bool:
        try:
            self.sock.send_multipart(reply, flags=zmq.NOBLOCK)
            self._unsent = None
        except zmq.Again:  # the inproc pipe is full: again next step
            self._unsent = reply
        return True

    def close(self) -> None:
        self.sock.close(0)
