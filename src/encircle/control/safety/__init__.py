"""Guarantees on top of the avoidance filters (docs/design.md §3.2, §6): the feasibility check of a
scenario's speeds against the avoidance margin, the priority allocation of the acceleration budget
and the braking-barrier safety layer (a minimal-intervention filter ``u_safe = f(u_nominal, state)``)."""
