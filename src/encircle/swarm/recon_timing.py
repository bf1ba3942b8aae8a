"""How late a reconnaissance estimate may arrive and still be used (``swarm/recon.py`` ``ReceptionWatch``,
the receivers' validators): a small module the agent imports at start-up without the perception chain."""

from __future__ import annotations

from encircle.config.scenario import Scenario

#: capture→reception latency allowed for: camera-model detection (p99 0.10–0.13 s measured as processes)
CAMERA_MODEL_LATENCY_S = 0.5
#: ... and where a reconnaissance agent runs YOLO on its rendered frames (p99 2.3–2.6 s on the shared 2-core
#: machine, 2026-12-15; a frame waits for the detector's previous one, newest wins)
YOLO_LATENCY_S = 3.0
#: a designated target none of whose estimates was *received* this long is lost (s): its group holds at the
#: last estimate and the ground station flags it. With the station's 10 Hz check and a 20 Hz source, a
#: killed reconnaissance agent is flagged within about ``TARGET_LOST_S + 0.1 + 0.05`` s of its last
#: estimate, inside 1 s (docs/design.md §7)
TARGET_LOST_S = 0.8


def latency_allowance(scn: Scenario, given: float | None = None) -> float:
    """The longest capture→reception latency the receivers allow for (``ReceptionWatch``): ``given``, else
    :data:`YOLO_LATENCY_S` when the scenario has a reconnaissance agent on the YOLO path, else
    :data:`CAMERA_MODEL_LATENCY_S`."""
    if given is not None:
        return float(given)
    p = scn.perception
    yolo = p is not None and p.detector == "yolo" and (p.yolo.sources is None or len(p.yolo.sources) > 0)
    return YOLO_LATENCY_S if yolo else CAMERA_MODEL_LATENCY_S
