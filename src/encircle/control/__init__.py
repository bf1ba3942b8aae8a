"""Control laws: pure functions over ``(N, 3)`` arrays (DESIGN §3.2–§3.5)."""
