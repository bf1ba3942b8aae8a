"""A thin paho-mqtt (v2 callback API, MQTT v5) client for agents and the ground station.

* TCP_NODELAY on the socket (20 Hz small messages must not wait for Nagle);
* the network loop runs in paho's thread and reconnects by itself, backoff 0.1 s doubling to 2 s;
* subscriptions are remembered and made again on every connect whose CONNACK says the broker kept no
  session (``session_present`` false: first connect, broker restart without persistence, expiry);
* PUBACK / SUBACK reason codes >= 0x80 (e.g. 0x87 Not authorized when the ACL denies a QoS 1 publish)
  are counted per topic in ``publish_failures`` / ``subscribe_failures``;
* size bounds: the CONNECT carries the MQTT v5 *Maximum Packet Size* (``max_packet_size``, default
  ``broker.BrokerLimits().max_packet_size``), so a broker does not send this client anything bigger (it
  drops such a message for this client); ``publish`` refuses a packet above it (``PacketTooLarge``) and
  subscriptions are sent in SUBSCRIBE packets of at most half of it (a swarm of thousands of neighbours
  re-subscribes in several packets instead of one the broker would refuse);
* session takeover and reconnect storms: a DISCONNECT with reason 0x8E (*Session taken over*, sent by
  brokers that implement it; mosquitto 2.0.11 only closes the socket) counts in ``takeovers``; a
  connection that the broker drops within ``storm_uptime_s`` (5 s) of its CONNACK is *short*; from the
  second short connection in a row the reconnect waits ``storm_backoff_s`` (0.5 s) doubling to
  ``storm_max_backoff_s`` (30 s), so two clients with the same client id stop kicking each other off
  every 0.1 s; ``link_events`` lists (time, "taken_over" | "lost" | "connected", detail) and
  ``on_link_event`` is called with each.

Received messages go to ``on_message(topic, payload)`` in paho's thread; keep it short (validate, put on a
queue).
"""

from __future__ import annotations

import socket
import ssl
import threading
import time
from collections import Counter, defaultdict, deque
from collections.abc import Callable

import paho.mqtt.client as mqtt
from paho.mqtt.enums import CallbackAPIVersion
from paho.mqtt.packettypes import PacketTypes
from paho.mqtt.properties import Properties

OnMessage = Callable[[str, bytes], None]
OnLinkEvent = Callable[[float, str, str], None]

#: MQTT v5 DISCONNECT reason "Session taken over"
SESSION_TAKEN_OVER = 0x8E


class PacketTooLarge(ValueError):
    """A publish whose MQTT packet would exceed the client's (and the broker's) maximum packet size."""


def _default_max_packet() -> int:
    from encircle.comms.broker import BrokerLimits

    return BrokerLimits().max_packet_size


def _utf8_len(s: str) -> int:
    return len(s.encode("utf-8"))


def stop_loop(client: mqtt.Client) -> None:
    """``client.loop_stop()``, safe against its network thread ending meanwhile: paho's ``loop_stop``
    checks its thread and then joins it, and the thread sets it to None as it ends (after a DISCONNECT,
    or a lost connection), so between the two the join raised ``AttributeError: 'NoneType' object has
    no attribute 'join'`` (an agent exited with code 1 at its mission's end in a CI run). A thread that
    is gone needs no join."""
    try:
        client.loop_stop()
    except AttributeError:
        if getattr(client, "_thread", None) is not None:  # not that race: a real error
            raise


class MqttClient:
    def __init__(
        self,
        client_id: str,
        host: str = "127.0.0.1",
        port: int = 1883,
        *,
        username: str | None = None,
        password: str | None = None,
        ca_cert: str | None = None,
        keepalive_s: int = 5,
        on_message: OnMessage | None = None,
        session_expiry_s: int = 0,
        will: tuple[str, bytes, int, bool] | tuple[str, bytes, int, bool, Properties | None] | None = None,
        min_backoff_s: float = 0.1,
        max_backoff_s: float = 2.0,
        max_packet_size: int | None = None,
        storm_uptime_s: float = 5.0,
        storm_backoff_s: float = 0.5,
        storm_max_backoff_s: float = 30.0,
        on_link_event: OnLinkEvent | None = None,
    ):
        self.host, self.port, self.keepalive_s = host, port, keepalive_s
        self.client_id = client_id
        self.max_packet_size = int(max_packet_size) if max_packet_size is not None else _default_max_packet()
        self.min_backoff_s, self.max_backoff_s = float(min_backoff_s), float(max_backoff_s)
        self.storm_uptime_s, self.storm_backoff_s = float(storm_uptime_s), float(storm_backoff_s)
        self.storm_max_backoff_s = float(storm_max_backoff_s)
        self.on_link_event = on_link_event
        self.on_message = on_message
        self.session_expiry_s = session_expiry_s
        self._c = mqtt.Client(CallbackAPIVersion.VERSION2, client_id=client_id, protocol=mqtt.MQTTv5)
        if username is not None:
            self._c.username_pw_set(username, password)
        if ca_cert is not None:
            self._c.tls_set(ca_certs=str(ca_cert), cert_reqs=ssl.CERT_REQUIRED, tls_version=ssl.PROTOCOL_TLS_CLIENT)
        if will is not None:
            self._c.will_set(*will)
        # paho annotates int, floats work: it only compares, doubles and sleeps on them
        self._c.reconnect_delay_set(min_backoff_s, max_backoff_s)  # type: ignore[arg-type]
        self._c.on_socket_open = self._on_socket_open
        self._c.on_connect = self._on_connect
        self._c.on_disconnect = self._on_disconnect
        self._c.on_connect_fail = self._on_connect_fail
        self._c.on_message = self._on_message
        self._c.on_publish = self._on_publish
        self._c.on_subscribe = self._on_subscribe
        self._lock = threading.RLock()
        self._subs: dict[str, int] = {}
        self._pub_mid: dict[int, str] = {}
        self._sub_mid: dict[int, list[str]] = {}
        self._pub_early: dict[int, int] = {}
        self._sub_early: dict[int, list[int]] = {}
        self.connected = threading.Event()
        self.connects = 0
        self.disconnects = 0
        self.resubscribes = 0
        #: CONNACK reason code of the last connect attempt that got one (0 = success)
        self.last_connack: int | None = None
        self.publish_failures: defaultdict[str, Counter[int]] = defaultdict(Counter)
        self.subscribe_failures: defaultdict[str, Counter[int]] = defaultdict(Counter)
        #: DISCONNECTs with reason 0x8E, connections the broker dropped (any reason), short ones in a row
        self.takeovers = 0
        self.lost = 0
        self.short_in_row = 0
        self.link_events: deque[tuple[float, str, str]] = deque(maxlen=256)
        self._connected_at: float | None = None
        #: time.time() of the last takeover or short connection (``-inf``: none)
        self.trouble_at = float("-inf")
        self._stopping = False
        self._started = False

    # ------------------------------------------------------------------------------------------- control

    @property
    def paho(self) -> mqtt.Client:
        return self._c

    def start(self) -> MqttClient:
        """Connect in the background (retries until the broker is up) and start the network thread."""
        props = Properties(PacketTypes.CONNECT)
        props.SessionExpiryInterval = self.session_expiry_s
        props.MaximumPacketSize = self.max_packet_size
        self._stopping = False
        self._c.connect_async(
            self.host, self.port, keepalive=self.keepalive_s, clean_start=mqtt.MQTT_CLEAN_START_FIRST_ONLY, properties=props
        )
        self._c.loop_start()
        self._started = True
        return self

    def wait_connected(self, timeout_s: float = 5.0) -> bool:
        return self.connected.wait(timeout_s)

    def stop(self) -> None:
        self._stopping = True
        if self._started:
            self._c.disconnect()
            stop_loop(self._c)
            self._started = False
        self.connected.clear()

    def __enter__(self) -> MqttClient:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def subscribe(self, topic_filter: str, qos: int = 0) -> None:
        """Subscribe now if connected, and again on every connect without a session."""
        with self._lock:
            self._subs[topic_filter] = qos
        if self.connected.is_set():
            self._subscribe_chunks(self._c, [(topic_filter, qos)])

    def _subscribe_chunks(self, client: mqtt.Client, subs: list[tuple[str, int]]) -> None:
        """SUBSCRIBE packets of at most half the maximum packet size each."""
        budget = max(64, self.max_packet_size // 2 - 16)
        chunk: list[tuple[str, int]] = []
        size = 0
        for t, q in subs + [("", -1)]:
            n = _utf8_len(t) + 3
            if chunk and (q < 0 or size + n > budget):
                rc, mid = client.subscribe(chunk)
                if rc == mqtt.MQTT_ERR_SUCCESS:
                    self._record(self._sub_mid, self._sub_early, mid, [c for c, _ in chunk], self._count_suback)
                chunk, size = [], 0
            if q >= 0:
                chunk.append((t, q))
                size += n

    def packet_size(self, topic: str, payload: bytes | bytearray, properties_len: int = 0) -> int:
        """Size of the PUBLISH packet for this topic and payload (upper bound: 4-byte remaining length,
        packet id, properties)."""
        return 1 + 4 + 2 + _utf8_len(topic) + 2 + 4 + properties_len + len(payload)

    def check_size(self, topic: str, payload: bytes | bytearray, properties_len: int = 0) -> None:
        n = self.packet_size(topic, payload, properties_len)
        if n > self.max_packet_size:
            raise PacketTooLarge(f"publish on {topic!r}: {n}-byte packet > maximum packet size {self.max_packet_size} B")

    def publish(
        self, topic: str, payload: bytes, qos: int = 0, retain: bool = False, properties: Properties | None = None
    ) -> mqtt.MQTTMessageInfo:
        """Publish; ``PacketTooLarge`` if the packet would exceed ``max_packet_size``."""
        self.check_size(topic, payload, 0 if properties is None else len(properties.pack()))
        # Never call into paho while holding self._lock: paho calls on_publish with its own
        # _out_message_mutex held, and publish() takes that mutex (lock-order inversion otherwise).
        info = self._c.publish(topic, payload, qos=qos, retain=retain, properties=properties)
        if info.rc in (mqtt.MQTT_ERR_SUCCESS, mqtt.MQTT_ERR_NO_CONN):
            self._record(self._pub_mid, self._pub_early, info.mid, topic, self._count_puback)
        return info

    def _record(self, pending, early, mid, what, count) -> None:
        """Remember what a mid was for; if its ack already arrived (race with paho's thread), count it."""
        with self._lock:
            codes = early.pop(mid, None)
            if codes is None:
                pending[mid] = what
                return
        count(what, codes)

    def failures(self, topic: str | None = None) -> int:
        """Number of PUBACKs with reason code >= 0x80 (for one topic, or all)."""
        if topic is not None:
            return sum(self.publish_failures.get(topic, Counter()).values())
        return sum(sum(c.values()) for c in self.publish_failures.values())

    # ------------------------------------------------------------------------------------------- callbacks

    def _on_socket_open(self, client, userdata, sock) -> None:
        try:
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        except (OSError, AttributeError):
            pass

    def _on_connect(self, client, userdata, flags, reason_code, properties) -> None:
        self.last_connack = reason_code.value
        if reason_code.is_failure:
            return
        with self._lock:
            self.connects += 1
            subs = list(self._subs.items()) if not flags.session_present else []
            if subs and self.connects > 1:
                self.resubscribes += 1
        if subs:
            self._subscribe_chunks(client, subs)
        self._connected_at = time.monotonic()
        self._link_event("connected", f"connect {self.connects}")
        self.connected.set()

    def _on_connect_fail(self, client, userdata) -> None:
        self.connected.clear()

    def _on_disconnect(self, client, userdata, flags, reason_code, properties) -> None:
        self.connected.clear()
        self.disconnects += 1
        if self._stopping:
            return
        code = getattr(reason_code, "value", reason_code)
        up = None if self._connected_at is None else time.monotonic() - self._connected_at
        self._connected_at = None
        with self._lock:
            self.lost += 1
            taken = code == SESSION_TAKEN_OVER
            if taken:
                self.takeovers += 1
            if taken or (up is not None and up < self.storm_uptime_s):
                self.short_in_row += 1
                self.trouble_at = time.time()
            else:
                self.short_in_row = 0
            delay = self.reconnect_delay()
        # the next reconnect waits `delay` (paho doubles from its minimum on failed attempts)
        client.reconnect_delay_set(delay, max(delay, self.max_backoff_s))  # type: ignore[arg-type]
        up_s = "" if up is None else f" after {up:.2f} s up"
        what = "taken_over" if taken else "lost"
        self._link_event(what, f"reason 0x{int(code):02X}{up_s}, reconnect in {delay:.2f} s ({self.short_in_row} short in a row)")

    def reconnect_delay(self) -> float:
        """Wait before the next reconnect: the normal minimum, or the storm backoff from the second short
        connection in a row (``storm_backoff_s`` doubling to ``storm_max_backoff_s``)."""
        k = self.short_in_row
        if k < 2:
            return self.min_backoff_s
        return min(self.storm_max_backoff_s, self.storm_backoff_s * 2.0 ** (k - 2))

    def degraded(self, window_s: float = 10.0) -> bool:
        """A takeover or a short connection in the last ``window_s``, or a storm now."""
        return self.storm or time.time() - self.trouble_at < window_s

    @property
    def storm(self) -> bool:
        """Reconnect storm: at least two connections in a row dropped soon after they were made."""
        return self.short_in_row >= 2

    def _link_event(self, what: str, detail: str) -> None:
        ev = (time.time(), what, detail)
        self.link_events.append(ev)
        cb = self.on_link_event
        if cb is not None:
            try:
                cb(*ev)
            except Exception:  # a callback must not break paho's thread
                pass

    def _on_message(self, client, userdata, msg) -> None:
        cb = self.on_message
        if cb is not None:
            cb(msg.topic, msg.payload)

    def _on_publish(self, client, userdata, mid, reason_code, properties) -> None:
        with self._lock:
            topic = self._pub_mid.pop(mid, None)
            if topic is None:
                self._pub_early[mid] = reason_code.value
                return
        self._count_puback(topic, reason_code.value)

    def _on_subscribe(self, client, userdata, mid, reason_codes, properties) -> None:
        codes = [rc.value for rc in reason_codes]
        with self._lock:
            topics = self._sub_mid.pop(mid, None)
            if topics is None:
                self._sub_early[mid] = codes
                return
        self._count_suback(topics, codes)

    def _count_puback(self, topic: str, code: int) -> None:
        if code >= 0x80:
            with self._lock:
                self.publish_failures[topic][code] += 1

    def _count_suback(self, topics: list[str], codes: list[int]) -> None:
        with self._lock:
            for t, code in zip(topics, codes):
                if code >= 0x80:
                    self.subscribe_failures[t][code] += 1
