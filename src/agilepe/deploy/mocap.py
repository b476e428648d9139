"""Motion-capture sources: a small UDP pose stream, and the common systems via `motioncapture`.

UDP format (one datagram per body and sample, little-endian, 56 bytes)::

    offset size  field
    0      4     magic b"APMC"
    4      1     version (1)
    5      1     body id (uint8; the runtime's config maps ids to agents)
    6      2     flags (uint16; bit 0: tracked — an untracked sample carries no pose)
    8      8     sequence number (uint64, per body, increasing)
    16     8     sample time (float64, s; the sender's monotonic clock — on one machine the
                 runtime's own `time.monotonic`, so the mocap-to-command latency is measurable)
    24     12    position x, y, z (float32, m, world ENU, origin at the arena floor centre)
    36     16    attitude w, x, y, z (float32, FLU body → ENU world)
    52     4     reserved (0)

The simulated vehicle sends it; a bridge from any mocap system's SDK can send it too.
"""

from __future__ import annotations

import queue
import socket
import struct
import threading
from dataclasses import dataclass

import numpy as np

MAGIC = b"APMC"
VERSION = 1
_PACKET = struct.Struct("<4sBBHQd3f4f4x")
PACKET_SIZE = _PACKET.size
TRACKED = 1


@dataclass(frozen=True)
class Sample:
    """One pose of one body, as it arrived."""

    body: int
    seq: int
    t: float
    """Sample time (s, the source's clock)."""
    pos: np.ndarray
    quat: np.ndarray
    tracked: bool
    received: float
    """Local monotonic time (s) it arrived."""


def pack(body: int, seq: int, t: float, pos, quat, tracked: bool = True) -> bytes:
    """One UDP datagram of the format above."""
    p = np.asarray(pos, np.float32)
    q = np.asarray(quat, np.float32)
    flags = TRACKED if tracked else 0
    return _PACKET.pack(MAGIC, VERSION, body, flags, seq, t, *p, *q)


def unpack(data: bytes, received: float) -> Sample | None:
    """The sample in a datagram, or None for anything not of this format."""
    if len(data) != PACKET_SIZE:
        return None
    magic, version, body, flags, seq, t, *rest = _PACKET.unpack(data)
    if magic != MAGIC or version != VERSION:
        return None
    pos = np.array(rest[:3], np.float64)
    quat = np.array(rest[3:], np.float64)
    return Sample(body, seq, t, pos, quat, bool(flags & TRACKED), received)


class UdpMocap:
    """Receives the UDP pose stream on a local port; `poll` never blocks."""

    def __init__(self, host: str = "127.0.0.1", port: int = 0, clock=None):
        import time

        self._clock = clock or time.monotonic
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.sock.bind((host, port))
        self.sock.setblocking(False)
        self.malformed = 0

    @property
    def address(self) -> tuple[str, int]:
        """(host, port) the stream is received on."""
        return self.sock.getsockname()

    def poll(self) -> list[Sample]:
        """Every sample that arrived since the last call, in arrival order."""
        out = []
        while True:
            try:
                data = self.sock.recv(2048)
            except (BlockingIOError, InterruptedError):
                return out
            except OSError:
                return out
            s = unpack(data, self._clock())
            if s is None:
                self.malformed += 1
            else:
                out.append(s)

    def close(self) -> None:
        """Release the socket."""
        self.sock.close()


class UdpMocapSender:
    """Sends samples of the format above to one address (the simulated vehicle uses it)."""

    def __init__(self, address: tuple[str, int]):
        self.address = address
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._seq: dict[int, int] = {}

    def send(self, body: int, t: float, pos, quat, tracked: bool = True) -> None:
        """Send one pose of `body` with the next sequence number."""
        seq = self._seq.get(body, 0) + 1
        self._seq[body] = seq
        self.sock.sendto(pack(body, seq, t, pos, quat, tracked), self.address)

    def close(self) -> None:
        """Release the socket."""
        self.sock.close()


class MotionCaptureSource:
    """Vicon, OptiTrack, Qualisys, VRPN and others through the `motioncapture` package.

    Its SDKs block until the next frame, so a thread reads frames into a queue that `poll`
    drains. Rigid bodies are matched by name (`bodies` maps names to body ids). Set the mocap
    system's world frame to ENU with its origin at the arena floor centre.
    """

    def __init__(self, system: str, hostname: str, bodies: dict[str, int], clock=None):
        import time

        try:
            import motioncapture
        except ImportError:
            raise RuntimeError(
                "mocap source 'motioncapture' needs the optional extra: pip install agilepe[mocap]"
            ) from None
        self._clock = clock or time.monotonic
        self._mc = motioncapture.connect(system, {"hostname": hostname})
        self._bodies = dict(bodies)
        self._queue: queue.Queue[Sample] = queue.Queue()
        self._seq = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def _read(self) -> None:
        while not self._stop.is_set():
            self._mc.waitForNextFrame()
            now = self._clock()
            self._seq += 1
            for name, obj in self._mc.rigidBodies.items():
                if name not in self._bodies:
                    continue
                q = obj.rotation  # motioncapture gives (w, x, y, z) as a quaternion object
                quat = np.array([q.w, q.x, q.y, q.z], np.float64)
                pos = np.asarray(obj.position, np.float64)
                self._queue.put(Sample(self._bodies[name], self._seq, now, pos, quat, True, now))

    def poll(self) -> list[Sample]:
        """Every sample read since the last call."""
        out = []
        while True:
            try:
                out.append(self._queue.get_nowait())
            except queue.Empty:
                return out

    def close(self) -> None:
        """Stop the reader thread (it ends after the next frame)."""
        self._stop.set()
