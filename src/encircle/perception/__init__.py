"""Perception: camera model, detectors, target localization (Eqs. 37–41) and target filtering.

Submodules are imported explicitly (``from encircle.perception.camera import ...``) so that optional
heavy dependencies of one detector never load for another.
"""
