"""The transport an agent (or the ground station) talks through, and what an agent keeps of its neighbours.

``Transport`` is the one interface (docs/design.md §3.8): ``subscribe(filter)``, ``publish(topic, payload, qos,
retain, expiry_s)``, ``poll() -> [(t_received, topic, payload), ...]`` (messages due now, in order),
``wait(timeout_s)`` (block until something may be due), ``connected``, ``clock()`` and ``close()``.
The agent's control code only sees what ``poll`` returns, so it is the same code over

* ``InProcessTransport`` (endpoints of one ``InProcessBus``): a virtual or wall clock; per-receiver delay,
  jitter and loss (``faults.LinkImpairment``), a communication range (messages farther than ``range_m``
  between publisher and receiver are not delivered), retained messages with expiry, last wills, and a
  "broker down" switch;
* ``MqttTransport``: paho-mqtt MQTT v5 through ``comms.mqtt_client.MqttClient`` (TCP_NODELAY, reconnect
  backoff 0.1-2 s, re-subscribe), with the same impairment applied on reception.

``NeighbourTable`` keeps each neighbour's newest accepted state (by sequence number), its age, and its
position extrapolated by its velocity for that age, but for at most ``max_age_s`` (a held or lost
neighbour is not extrapolated away). Two horizons (docs/design.md §7):

* a neighbour whose newest state is older than ``max_age_s`` (0.25 s = 5 periods by default) is *not
  fresh*: it leaves consensus (the remaining weights are renormalized to the same in-degree,
  ``renormalize_weights``) until a fresh state arrives;
* it stays in *avoidance* while its newest state is younger than ``avoid_age_s`` (10 s by default): a late
  or silent neighbour may still be flying where it was last heard. ``avoidance_inputs`` turns the view
  into the avoidance filter's neighbour states: the bounded extrapolation, at rest after ``max_age_s``,
  moved towards the receiver by ``v_max (age - max_age_s)`` (at most ``margin_max_m`` and half the
  distance), so the same law keeps its distance from the worst place the neighbour may have reached.

Every change (left / rejoined consensus, forgotten by avoidance) is logged as an event.
"""

from __future__ import annotations

import heapq
import itertools
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np
from paho.mqtt.client import topic_matches_sub

Received = tuple[float, str, bytes]

__all__ = [
    "Transport",
    "Received",
    "InProcessBus",
    "InProcessTransport",
    "MqttTransport",
    "NeighbourTable",
    "NeighbourView",
    "renormalize_weights",
    "avoidance_inputs",
    "topic_matches",
]


def topic_matches(topic_filter: str, topic: str) -> bool:
    """MQTT filter matching (``+``, ``#``), paho's implementation."""
    return topic_matches_sub(topic_filter, topic)


@runtime_checkable
class Transport(Protocol):
    def clock(self) -> float: ...

    @property
    def connected(self) -> bool: ...

    def subscribe(self, topic_filter: str, qos: int = 0) -> None: ...

    def publish(self, topic: str, payload: bytes, qos: int = 0, retain: bool = False, expiry_s: int | None = None) -> None: ...

    def poll(self) -> list[Received]: ...

    def wait(self, timeout_s: float) -> None: ...

    def close(self) -> None: ...

    def kill(self) -> None:
        """Drop the connection as a dying process does (no clean disconnect): the last will goes out."""
        ...


class _DelayQueue:
    """Messages waiting for their delivery time (impairment delay); thread-safe."""

    def __init__(self) -> None:
        self._heap: list[tuple[float, int, Received]] = []
        self._count = itertools.count()
        self._lock = threading.Lock()

    def push(self, due: float, item: Received) -> None:
        with self._lock:
            heapq.heappush(self._heap, (due, next(self._count), item))

    def pop_due(self, now: float) -> list[Received]:
        out = []
        with self._lock:
            while self._heap and self._heap[0][0] <= now:
                out.append(heapq.heappop(self._heap)[2])
        return out

    def next_due(self) -> float | None:
        with self._lock:
            return self._heap[0][0] if self._heap else None

    def clear(self) -> None:
        with self._lock:
            self._heap.clear()


# ----------------------------------------------------------------------------------------- in process


class InProcessBus:
    """A broker in the same process. ``clock`` is shared by every endpoint (a virtual clock for
    simulation, ``time.time`` otherwise). ``range_m``: no delivery beyond this distance between the
    publisher's and the receiver's positions (endpoints give a ``position()`` callable)."""

    def __init__(self, clock: Callable[[], float] = time.time, range_m: float | None = None):
        self.clock = clock
        self.range_m = range_m
        self.endpoints: list[InProcessTransport] = []
        self._retained: dict[str, tuple[bytes, float | None]] = {}
        self.down = False
        self.delivered = 0
        self.out_of_range = 0

    def endpoint(self, name: str, position: Callable[[], np.ndarray] | None = None, impairment=None) -> InProcessTransport:
        ep = InProcessTransport(self, name, position, impairment)
        self.endpoints.append(ep)
        return ep

    def set_down(self, down: bool) -> None:
        """Broker stopped (True) / started again (False). While down nothing is delivered; retained
        messages are lost on the stop (like mosquitto with ``persistence false``)."""
        if down and not self.down:
            self._retained.clear()
            for ep in self.endpoints:
                ep._delayed.clear()
        self.down = down

    def _route(self, sender: InProcessTransport, topic: str, payload: bytes, retain: bool, expiry_s) -> None:
        if self.down or not sender.alive:
            return
        now = self.clock()
        if retain:
            if payload:
                self._retained[topic] = (payload, None if expiry_s is None else now + expiry_s)
            else:
                self._retained.pop(topic, None)
        p_src = sender.position() if (self.range_m is not None and sender.position is not None) else None
        for ep in self.endpoints:
            if not ep.alive or not any(topic_matches(f, topic) for f in ep.filters):
                continue
            if p_src is not None and ep.position is not None and self.range_m is not None:
                if float(np.linalg.norm(np.asarray(ep.position()) - p_src)) > self.range_m:
                    self.out_of_range += 1
                    continue
            ep._deliver(now, topic, payload)

    def _retained_for(self, topic_filter: str) -> list[tuple[str, bytes]]:
        now = self.clock()
        out = []
        for t, (p, exp) in list(self._retained.items()):
            if exp is not None and now >= exp:
                del self._retained[t]
                continue
            if topic_matches(topic_filter, t):
                out.append((t, p))
        return out


class InProcessTransport:
    """One client of an ``InProcessBus``."""

    def __init__(self, bus: InProcessBus, name: str, position=None, impairment=None):
        self.bus = bus
        self.name = name
        self.position = position
        self.impairment = impairment
        self.filters: list[str] = []
        self.alive = True
        self.will: tuple[str, bytes, bool] | None = None
        self._delayed = _DelayQueue()
        self._ready: deque[Received] = deque()
        self.published = 0

    def clock(self) -> float:
        return self.bus.clock()

    @property
    def connected(self) -> bool:
        return self.alive and not self.bus.down

    def set_will(self, topic: str, payload: bytes, retain: bool = True) -> None:
        self.will = (topic, payload, retain)

    def subscribe(self, topic_filter: str, qos: int = 0) -> None:
        self.filters.append(topic_filter)
        if not self.bus.down:
            for t, p in self.bus._retained_for(topic_filter):
                self._deliver(self.bus.clock(), t, p)

    def publish(self, topic: str, payload: bytes, qos: int = 0, retain: bool = False, expiry_s: int | None = None) -> None:
        self.published += 1
        self.bus._route(self, topic, bytes(payload), retain, expiry_s)

    def _deliver(self, now: float, topic: str, payload: bytes) -> None:
        due = now if self.impairment is None else self.impairment.schedule(now)
        if due is None:
            return
        self.bus.delivered += 1
        if due <= now:
            self._ready.append((now, topic, payload))
        else:
            self._delayed.push(due, (due, topic, payload))

    def poll(self) -> list[Received]:
        out = list(self._ready)
        self._ready.clear()
        delayed = self._delayed.pop_due(self.bus.clock())
        if delayed:
            out.extend(delayed)
        return out

    def wait(self, timeout_s: float) -> None:  # nothing arrives asynchronously in process
        return None

    def kill(self) -> None:
        """The process dies: its last will goes out (the broker noticed the dropped connection)."""
        if not self.alive:
            return
        if self.will is not None and not self.bus.down:
            t, p, r = self.will
            self.bus._route(self, t, p, r, None)
        self.alive = False

    def close(self) -> None:
        self.alive = False


# ------------------------------------------------------------------------------------------------ MQTT


class MqttTransport:
    """``Transport`` over a real broker (paho-mqtt, MQTT v5). ``impairment`` (optional) is applied on
    reception: the message is dropped or held for its delay before ``poll`` returns it."""

    def __init__(
        self,
        client_id: str,
        host: str = "127.0.0.1",
        port: int = 1883,
        *,
        username=None,
        password=None,
        ca_cert=None,
        will: tuple[str, bytes, int, bool, int | None] | None = None,
        impairment=None,
        keepalive_s: int = 2,
        on_raw: Callable[[float, str, bytes], None] | None = None,
        on_link_event: Callable[[float, str, str], None] | None = None,
    ):
        from paho.mqtt.packettypes import PacketTypes
        from paho.mqtt.properties import Properties

        from encircle.comms.mqtt_client import MqttClient

        self._Properties, self._PacketTypes = Properties, PacketTypes
        will_arg = None
        if will is not None:
            topic, payload, qos, retain, expiry = will
            props = None
            if expiry is not None:
                props = Properties(PacketTypes.WILLMESSAGE)
                props.MessageExpiryInterval = int(expiry)
            will_arg = (topic, payload, qos, retain, props)
        self.impairment = impairment
        self.on_raw = on_raw
        self._ready: deque[Received] = deque()
        self._delayed = _DelayQueue()
        self._cv = threading.Condition()
        self.client = MqttClient(
            client_id,
            host,
            port,
            username=username,
            password=password,
            ca_cert=ca_cert,
            keepalive_s=keepalive_s,
            on_message=self._on_message,
            will=will_arg,
            on_link_event=on_link_event,
        )
        self.received = 0

    def clock(self) -> float:
        return time.time()

    def start(self) -> MqttTransport:
        self.client.start()
        return self

    def wait_connected(self, timeout_s: float = 10.0) -> bool:
        return self.client.wait_connected(timeout_s)

    @property
    def connected(self) -> bool:
        return self.client.connected.is_set()

    @property
    def degraded(self) -> bool:
        """The client saw its session taken over or a reconnect storm in the last 10 s (``MqttClient``)."""
        return self.client.degraded()

    def subscribe(self, topic_filter: str, qos: int = 0) -> None:
        self.client.subscribe(topic_filter, qos)

    def publish(self, topic: str, payload: bytes, qos: int = 0, retain: bool = False, expiry_s: int | None = None) -> None:
        if expiry_s is None:
            self.client.publish(topic, payload, qos=qos, retain=retain)
            return
        props = self._Properties(self._PacketTypes.PUBLISH)
        props.MessageExpiryInterval = int(expiry_s)
        self.client.publish(topic, payload, qos=qos, retain=retain, properties=props)

    def _on_message(self, topic: str, payload: bytes) -> None:  # paho's thread
        now = time.time()
        self.received += 1
        if self.on_raw is not None:
            self.on_raw(now, topic, payload)
        if self.impairment is not None and self.impairment.active:
            due = self.impairment.schedule(now)
            if due is None:
                return
            if due > now:
                self._delayed.push(due, (due, topic, payload))
                with self._cv:
                    self._cv.notify_all()
                return
        with self._cv:
            self._ready.append((now, topic, payload))
            self._cv.notify_all()

    def poll(self) -> list[Received]:
        with self._cv:
            out = list(self._ready)
            self._ready.clear()
        delayed = self._delayed.pop_due(time.time())
        if delayed:
            out.extend(delayed)
        return out

    def wait(self, timeout_s: float) -> None:
        """Block until a message is ready, a delayed one falls due, or ``timeout_s`` passes."""
        nd = self._delayed.next_due()
        if nd is not None:
            timeout_s = min(timeout_s, max(0.0, nd - time.time()))
        with self._cv:
            if not self._ready and timeout_s > 0:
                self._cv.wait(timeout_s)

    def close(self) -> None:
        self.client.stop()

    def kill(self) -> None:
        """Stop the network loop and close the socket without an MQTT DISCONNECT, as a killed process
        does: the broker notices the lost connection and publishes the last will."""
        from encircle.comms.mqtt_client import stop_loop

        paho = self.client.paho
        stop_loop(paho)
        sock = paho.socket()
        if sock is not None:
            sock.close()


# ------------------------------------------------------------------------------------- neighbour table


@dataclass
class NeighbourView:
    """What the control law may use at one instant. Arrays over the table's neighbours, ``(J,)``/``(J, 3)``."""

    ids: np.ndarray
    pos: np.ndarray  # extrapolated by velocity for the age (NaN where never heard)
    vel: np.ndarray
    age: np.ndarray  # s (inf where never heard)
    fresh: np.ndarray  # bool: age <= max_age (consensus)
    mode: np.ndarray | None = None  # (J,) int: the Mode in each neighbour's newest state (None: not known)
    avoid: np.ndarray | None = None  # bool: age <= avoid_age (avoidance); None: the fresh ones

    def __post_init__(self) -> None:
        if self.avoid is None:
            self.avoid = np.asarray(self.fresh, dtype=bool).copy()

    def select(self, ids: Sequence[int]) -> np.ndarray:
        """Row indices of ``ids`` in this view."""
        index = {int(j): k for k, j in enumerate(self.ids)}
        return np.array([index[int(j)] for j in ids], dtype=np.intp)


def renormalize_weights(w: np.ndarray, fresh: np.ndarray) -> np.ndarray:
    """Consensus weights without the stale neighbours, scaled so the in-degree ``Σ w`` is unchanged.
    All stale: all zero (the agent follows the target through its pinning term alone)."""
    w = np.asarray(w, dtype=float)
    out = np.where(fresh, w, 0.0)
    s = out.sum()
    if s > 0:
        out *= w.sum() / s
    return out


def avoidance_inputs(
    view: NeighbourView, own_pos, stale_s: float, v_max_mps: float, margin_max_m: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The neighbour states the avoidance filter (Eq. 5 and the other filters) sees: ``(rows, pos, vel)``
    for every neighbour in ``view.avoid`` that was ever heard, ``rows`` its rows in the view.

    A neighbour older than ``stale_s`` is taken at rest (its velocity is not known any more) at its
    bounded extrapolation (``view.pos``), moved towards ``own_pos`` by
    ``min(v_max_mps (age - stale_s), margin_max_m, |own_pos - pos| / 2)``: the law keeps its safety
    distance from the nearest point the neighbour may have reached since (never past the receiver)."""
    assert view.avoid is not None
    rows = np.nonzero(view.avoid & np.isfinite(view.pos).all(axis=1))[0]
    pos, vel = view.pos[rows].copy(), view.vel[rows].copy()
    late = np.clip(view.age[rows] - stale_s, 0.0, None)
    held = late > 0
    if held.any():
        vel[held] = 0.0
        d = np.asarray(own_pos, float)[None] - pos[held]
        dist = np.linalg.norm(d, axis=1)
        shift = np.minimum(np.minimum(v_max_mps * late[held], margin_max_m), 0.5 * dist)
        unit = np.divide(d, dist[:, None], out=np.zeros_like(d), where=dist[:, None] > 0)
        pos[held] += unit * shift[:, None]
    return rows, pos, vel


@dataclass
class _Entry:
    seq: int = -1
    t_valid: float = -np.inf
    t_recv: float = -np.inf
    pos: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    vel: np.ndarray = field(default_factory=lambda: np.zeros(3))
    mode: int = 0


class NeighbourTable:
    """Newest accepted state per neighbour; see the module docstring.

    ``update`` keeps a state only when it is newer than the one held: a later validity time (the
    sender's timestamp), or the same time with a higher sequence number. The sequence number is not the
    order: ``comms.validate.MessageValidator`` has already rejected replays, duplicates and implausible
    sequence jumps, and a sender that restarts (sequence numbers from 0 again) is newer by its time at once.
    ``view(now)`` ages every entry against ``now`` (the time the control law is evaluated for),
    extrapolates ``p + v * min(age, max_age_s)`` and flags freshness (consensus, ``age <= max_age_s``) and
    avoidance (``age <= avoid_age_s``, never shorter than ``max_age_s``); a change appends
    ``(now, neighbour, "joined" | "left" | "rejoined" | "forgotten", age)`` to ``events`` (and calls
    ``on_event``): "left" leaves consensus only, "forgotten" leaves avoidance too.
    """

    def __init__(
        self,
        ids: Iterable[int],
        max_age_s: float = 0.25,
        on_event: Callable | None = None,
        extrapolate: bool = True,
        avoid_age_s: float = 10.0,
    ):
        self.ids = np.array(sorted(int(i) for i in ids), dtype=np.intp)
        self.max_age_s = float(max_age_s)
        self.avoid_age_s = max(float(avoid_age_s), self.max_age_s)
        self._avoid: dict[int, bool] = {int(i): False for i in self.ids}
        self.on_event = on_event
        self.extrapolate = extrapolate
        self._e: dict[int, _Entry] = {int(i): _Entry() for i in self.ids}
        self._fresh: dict[int, bool] = {int(i): False for i in self.ids}
        self._heard: set[int] = set()
        self._left: set[int] = set()
        self.events: list[tuple[float, int, str, float]] = []
        self.updates = 0
        self.older_ignored = 0

    def __contains__(self, j: int) -> bool:
        return int(j) in self._e

    def update(self, sender: int, seq: int, t_valid: float, pos, vel, mode: int = 0, t_recv: float | None = None) -> bool:
        e = self._e.get(int(sender))
        if e is None:
            return False
        if (float(t_valid), int(seq)) <= (e.t_valid, e.seq):
            self.older_ignored += 1
            return False
        e.seq, e.t_valid, e.t_recv, e.mode = int(seq), float(t_valid), float(t_valid if t_recv is None else t_recv), int(mode)
        e.pos = np.asarray(pos, dtype=float).copy()
        e.vel = np.asarray(vel, dtype=float).copy()
        self._heard.add(int(sender))
        self.updates += 1
        return True

    def view(self, now: float) -> NeighbourView:
        J = len(self.ids)
        pos = np.full((J, 3), np.nan)
        vel = np.zeros((J, 3))
        age = np.full(J, np.inf)
        mode = np.zeros(J, np.int16)
        for k, j in enumerate(self.ids):
            e = self._e[int(j)]
            if e.seq < 0:
                continue
            a = now - e.t_valid
            age[k], mode[k] = a, e.mode
            vel[k] = e.vel
            pos[k] = e.pos + e.vel * min(a, self.max_age_s) if self.extrapolate else e.pos
        fresh = age <= self.max_age_s + 1e-9
        avoid = age <= self.avoid_age_s + 1e-9
        for k, j in enumerate(self.ids):
            j = int(j)
            f = bool(fresh[k])
            if f != self._fresh[j]:
                self._fresh[j] = f
                if f:
                    what = "rejoined" if j in self._left else "joined"
                else:
                    what = "left"
                    self._left.add(j)
                self._emit(now, j, what, float(age[k]))
            if bool(avoid[k]) != self._avoid[j]:
                self._avoid[j] = bool(avoid[k])
                if not avoid[k]:
                    self._emit(now, j, "forgotten", float(age[k]))
        return NeighbourView(self.ids.copy(), pos, vel, age, fresh, mode, avoid)

    def _emit(self, now: float, j: int, what: str, age: float) -> None:
        ev = (float(now), j, what, age)
        self.events.append(ev)
        if self.on_event is not None:
            self.on_event(*ev)
