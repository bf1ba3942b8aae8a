"""MQTT topic scheme of the swarm (``docs/design.md`` §3.8): the topic each message is published on, the
filters an agent subscribes to, and parsing a topic back into (swarm, message type, sender / address).

Topics (``<swarm>`` matches ``[A-Za-z0-9_-]{1,64}``)::

    encircle/<swarm>/state/<agent_id>        STATE from that agent (20 Hz)
    encircle/<swarm>/status/<agent_id>       STATUS from that agent
    encircle/<swarm>/ack/<agent_id>          ACK from that agent
    encircle/<swarm>/vehicle/<agent_id>      VEHICLE: that agent's flight controller (1 Hz, agents on one)
    encircle/<swarm>/target/<source_id>      TARGET estimates from that reconnaissance agent
    encircle/<swarm>/cmd/agent/<agent_id>    COMMAND for one agent      (ground station only)
    encircle/<swarm>/cmd/group/<group_id>    COMMAND for a hunter group (ground station only)
    encircle/<swarm>/cmd/all                 COMMAND for every agent    (ground station only)

A command for several agents is published once per agent topic with the same ``command_id``; each agent
acknowledges it on its own ack topic.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from .messages import (
    MAX_AGENT_ID,
    AckMessage,
    AddressKind,
    CommandMessage,
    Message,
    MsgType,
    StateMessage,
    StatusMessage,
    TargetEstimateMessage,
    VehicleStatusMessage,
)

TOPIC_ROOT = "encircle"
_SWARM_RE = re.compile(r"^[A-Za-z0-9_\-]{1,64}$")
_TOPIC_KIND_TYPE = {
    "state": MsgType.STATE,
    "status": MsgType.STATUS,
    "ack": MsgType.ACK,
    "target": MsgType.TARGET,
    "cmd": MsgType.COMMAND,
    "vehicle": MsgType.VEHICLE,
}


def _check_swarm(swarm: str) -> str:
    if not _SWARM_RE.match(swarm):
        raise ValueError(f"swarm name {swarm!r} must match [A-Za-z0-9_-]{{1,64}}")
    return swarm


def _check_id(agent_id: int) -> int:
    if not (isinstance(agent_id, int) and 0 <= agent_id <= MAX_AGENT_ID):
        raise ValueError(f"agent id {agent_id!r} must be an int in 0..{MAX_AGENT_ID}")
    return agent_id


def swarm_prefix(swarm: str) -> str:
    return f"{TOPIC_ROOT}/{_check_swarm(swarm)}"


def state_topic(swarm: str, agent_id: int) -> str:
    return f"{swarm_prefix(swarm)}/state/{_check_id(agent_id)}"


def status_topic(swarm: str, agent_id: int) -> str:
    return f"{swarm_prefix(swarm)}/status/{_check_id(agent_id)}"


def ack_topic(swarm: str, agent_id: int) -> str:
    return f"{swarm_prefix(swarm)}/ack/{_check_id(agent_id)}"


def vehicle_topic(swarm: str, agent_id: int) -> str:
    return f"{swarm_prefix(swarm)}/vehicle/{_check_id(agent_id)}"


def target_topic(swarm: str, source_id: int) -> str:
    return f"{swarm_prefix(swarm)}/target/{_check_id(source_id)}"


def command_topic(swarm: str, address_kind: AddressKind = AddressKind.ALL, address_id: int = 0) -> str:
    if address_kind == AddressKind.ALL:
        return f"{swarm_prefix(swarm)}/cmd/all"
    what = "agent" if address_kind == AddressKind.AGENT else "group"
    return f"{swarm_prefix(swarm)}/cmd/{what}/{_check_id(address_id)}"


def topic_for(swarm: str, msg: Message) -> str:
    """The topic a message is published on."""
    if isinstance(msg, StateMessage):
        return state_topic(swarm, msg.agent_id)
    if isinstance(msg, StatusMessage):
        return status_topic(swarm, msg.agent_id)
    if isinstance(msg, AckMessage):
        return ack_topic(swarm, msg.agent_id)
    if isinstance(msg, TargetEstimateMessage):
        return target_topic(swarm, msg.source_id)
    if isinstance(msg, CommandMessage):
        return command_topic(swarm, msg.address_kind, msg.address_id)
    if isinstance(msg, VehicleStatusMessage):
        return vehicle_topic(swarm, msg.agent_id)
    raise TypeError(f"not a message: {type(msg).__name__}")


def subscriptions(swarm: str, agent_id: int | None = None, group_id: int | None = None) -> list[str]:
    """Topic filters an agent subscribes to (``agent_id=None``: the ground station, everything)."""
    p = swarm_prefix(swarm)
    if agent_id is None:
        return [f"{p}/#"]
    subs = [f"{p}/state/+", f"{p}/target/+", f"{p}/cmd/agent/{_check_id(agent_id)}", f"{p}/cmd/all"]
    if group_id is not None:
        subs.append(f"{p}/cmd/group/{_check_id(group_id)}")
    return subs


@dataclass(frozen=True, slots=True)
class TopicInfo:
    swarm: str
    msg_type: MsgType
    #: sender id for state/status/ack/target; for commands, the address id (0 for all)
    sender_id: int | None
    address_kind: AddressKind | None = None

    @property
    def address_id(self) -> int | None:
        return self.sender_id if self.msg_type == MsgType.COMMAND else None


def _parse_id(s: str) -> int | None:
    if not s.isascii() or not s.isdigit() or (len(s) > 1 and s[0] == "0") or len(s) > 5:
        return None
    v = int(s)
    return v if v <= MAX_AGENT_ID else None


def parse_topic(topic: str) -> TopicInfo | None:
    """Parse a topic of the scheme; ``None`` for anything else (never raises)."""
    if not isinstance(topic, str):
        return None
    parts = topic.split("/")
    if len(parts) < 4 or parts[0] != TOPIC_ROOT or not _SWARM_RE.match(parts[1]):
        return None
    swarm, kind = parts[1], parts[2]
    mtype = _TOPIC_KIND_TYPE.get(kind)
    if mtype is None:
        return None
    if mtype == MsgType.COMMAND:
        if len(parts) == 4 and parts[3] == "all":
            return TopicInfo(swarm, mtype, 0, AddressKind.ALL)
        if len(parts) == 5 and parts[3] in ("agent", "group"):
            aid = _parse_id(parts[4])
            if aid is None:
                return None
            return TopicInfo(swarm, mtype, aid, AddressKind.AGENT if parts[3] == "agent" else AddressKind.GROUP)
        return None
    if len(parts) != 4:
        return None
    sid = _parse_id(parts[3])
    return None if sid is None else TopicInfo(swarm, mtype, sid)
