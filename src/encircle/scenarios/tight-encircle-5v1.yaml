# Tight-formation comparison (issue 12 item 7): paper-encircle-5v1 with the circle radius 1.5 m, so
# adjacent slots sit 2 r sin 36° = 1.76 m apart, inside Rc = 2.2 m (above Rs = 1.3 m): the spring acts at
# the formation itself and avoidance and tracking interact as in the paper's Table 4. Everything else as in
# paper-encircle-5v1. Written by scripts/make_stress_scenarios.py.
name: tight-encircle-5v1
description: 'paper-encircle-5v1 with a circle of 1.5 m: adjacent slots 1.76 m apart, inside Rc'
seed: 7
duration_s: 40.0
vehicle: {model: rigid_body}
avoidance: {method: hooke, form: paper, Rc_m: 2.2, Rs_m: 1.3, alpha: 10.0, beta: 2.0}
control:
  gains: {eta: 1.0}
noise:
  position_sigma_m: [0.02, 0.03]
  velocity_sigma_mps: 0.02
targets:
- id: T1
  trajectory:
    type: smooth_random
    start_m: [0.0, 0.0]
    mean_velocity_mps: [0.45, 0.4]
    wander_speed_mps: 0.3
    seed: 11
agents:
- id: h1
  start_m: [-8.0, -5.0]
  altitude_m: 5.0
- id: h2
  start_m: [-8.0, -2.5]
  altitude_m: 5.0
- id: h3
  start_m: [-8.0, 0.0]
  altitude_m: 5.0
- id: h4
  start_m: [-8.0, 2.5]
  altitude_m: 5.0
- id: h5
  start_m: [-8.0, 5.0]
  altitude_m: 5.0
groups:
- id: G1
  target: T1
  agents: [h1, h2, h3, h4, h5]
  topology: ring
  pinning: all
phases:
- t_start_s: 0.0
  speed_cap_mps: 3.0
  assignment: optimal
  formations:
    G1: {type: circle, radius_m: 1.5, phase_deg: 180.0}
metrics: {encirclement_threshold_m: 0.3}
