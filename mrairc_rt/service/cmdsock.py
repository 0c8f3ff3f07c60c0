"""The command socket: a ZeroMQ ROUTER in front of the command service, stepped in spare time.

Bounded work per step, whatever a client sends:

* a request is received frame by frame (NOBLOCK): the envelope (identity, the REQ delimiter), then at most
  ``MAX_BODY_FRAMES`` body frames; the frames of a request with more are discarded ``DISCARD_PER_STEP`` per
  step, across ticks if need be, and the request is refused with an error reply;
* ZeroMQ's ``MAXMSGSIZE`` drops an oversize frame before it is read; ``RCVHWM``/``SNDHWM`` bound the queues;
* a reply is sent NOBLOCK (a client that does not read its replies loses them: counted in ``reply_drops``);
* one multi-step reply (``status``) is in progress at a time.

With authentication on (``users``: ZAP User-Id -> ``auth.Peer``), the first frame of a request is received
without copying (``copy=False``) to read the User-Id that ZeroMQ attached to the connection at its handshake
(``service/zapsock.py``); ``receive`` returns that peer with the request, and the command service decides what
it may do.
"""

from __future__ import annotations

import zmq

from mrairc_rt import protocol as proto

MAX_BODY_FRAMES = 4  # a request is one frame; a few more are read to say so
MAX_ENVELOPE_FRAMES = 8  # routing identities (a ROUTER behind proxies adds some)
#: frames of a refused many-frame request dropped per spare-time step: ~2 us each in pyzmq (getsockopt + recv),
#: so one step stays within the spare-time step budget; several steps run per tick while the budget lasts
DISCARD_PER_STEP = 16
MAX_DEFERRED = 4  # replies that come later (identify), at most this many waiting


class CommandSocket:
    def __init__(self, ctx: zmq.Context, endpoint: str, max_message_bytes: int, hwm: int = 100,
                 users: dict | None = None) -> None:
        s = ctx.socket(zmq.ROUTER)
        self.users = users  # ZAP User-Id -> auth.Peer (None: authentication off)
        self.unknown_user = 0  # requests whose User-Id maps to no peer (refused)
        s.setsockopt(zmq.LINGER, 0)
        s.setsockopt(zmq.MAXMSGSIZE, int(max_message_bytes))
        s.setsockopt(zmq.RCVHWM, hwm)
        s.setsockopt(zmq.SNDHWM, hwm)
        self.sock = s
        self.endpoint = endpoint
        self.reply_drops = 0
        self.discarded_frames = 0
        self.job = None  # (envelope, generator) of a reply built over several steps
        self.deferred: list = []  # (envelope, commands.Deferred): replies that come later
        self._discard: list | None = None  # envelope of a request whose extra frames are being discarded
        self._events = s.getsockopt

    def bind(self) -> str:
        self.sock.bind(self.endpoint)
        self.endpoint = self.sock.getsockopt_string(zmq.LAST_ENDPOINT)
        return self.endpoint

    def readable(self) -> bool:
        """A request is waiting (one ZMQ_EVENTS call, ~1 us)."""
        return bool(self._events(zmq.EVENTS) & zmq.POLLIN)

    @property
    def discarding(self) -> bool:
        return self._discard is not None

    def receive(self):
        """One request: ``(envelope, body frames, peer)``, or None (nothing complete yet, or a refused request
        being discarded in steps). Never reads more than MAX_ENVELOPE_FRAMES + MAX_BODY_FRAMES + 1 frames.
        ``peer``: the sender's ``auth.Peer`` (None when authentication is off)."""
        s = self.sock
        if self._discard is not None:
            return self._discard_step()
        peer = None
        try:
            if self.users is None:
                first = s.recv(zmq.NOBLOCK)
            else:
                fr = s.recv(zmq.NOBLOCK, copy=False)
                try:
                    peer = self.users.get(fr.get("User-Id"))
                except zmq.ZMQError:  # no User-Id: not a connection our ZAP handler accepted
                    peer = None
                if peer is None:
                    self.unknown_user += 1
                first = fr.bytes
        except zmq.Again:
            return None
        env, body = [first], []
        in_env = True
        while s.getsockopt(zmq.RCVMORE):
            f = s.recv(zmq.NOBLOCK)
            if in_env:
                env.append(f)
                if f == b"":
                    in_env = False  # REQ delimiter: the body follows
                elif len(env) > MAX_ENVELOPE_FRAMES:  # DEALER: no delimiter; the identity was the only envelope
                    body, env, in_env = env[1:], env[:1], False
                continue
            body.append(f)
            if len(body) > MAX_BODY_FRAMES:
                self._discard = env
                return self._discard_step()
        if in_env:  # DEALER without delimiter: identity, then the body
            env, body = env[:1], env[1:]
        return env, body, peer

    def _discard_step(self):
        s = self.sock
        for _ in range(DISCARD_PER_STEP):
            if not s.getsockopt(zmq.RCVMORE):
                env, self._discard = self._discard, None
                self.reply(env, proto.error_reply(f"a request must be exactly one frame (got more than "
                                                  f"{MAX_BODY_FRAMES})"))
                return None
            s.recv(zmq.NOBLOCK)
            self.discarded_frames += 1
        return None

    def reply(self, env: list, reply) -> None:
        raw = reply if isinstance(reply, bytes) else proto.encode_reply(reply)
        try:
            self.sock.send_multipart(env + [raw], flags=zmq.NOBLOCK)
        except zmq.ZMQError:
            self.reply_drops += 1

    def defer(self, env: list, d) -> None:
        if len(self.deferred) >= MAX_DEFERRED:
            self.reply(env, proto.error_reply(f"too many replies pending (at most {MAX_DEFERRED}); try again"))
        else:
            self.deferred.append((env, d))

    def answer_deferred(self) -> None:
        """Send the deferred replies that are ready (spare time, every tick while any wait)."""
        for item in list(self.deferred):
            r = item[1].poll()
            if r is not None:
                self.deferred.remove(item)
                self.reply(item[0], r)

    def close(self) -> None:
        self.sock.close(0)
