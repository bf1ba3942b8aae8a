# Stress scenario (issue 12): 16 hunters on a circle of radius 7.64 m (about 3 m apart), each sent to
# the antipodal slot with the given assignment, so every path runs through the centre at once.
# Speed cap 3.0 m/s. Written by scripts/make_stress_scenarios.py.
name: stress-antipodal-16-v3
description: 16 hunters on a circle of 7.6 m, each to the antipodal slot, 3.0 m/s cap
seed: 1
duration_s: 28.0
targets:
- id: T
  trajectory:
    type: static
    position_m: [0.0, 0.0]
agents:
- id: h0
  start_m: [7.639, 0.0]
  altitude_m: 5.0
- id: h1
  start_m: [7.058, 2.923]
  altitude_m: 5.0
- id: h2
  start_m: [5.402, 5.402]
  altitude_m: 5.0
- id: h3
  start_m: [2.923, 7.058]
  altitude_m: 5.0
- id: h4
  start_m: [0.0, 7.639]
  altitude_m: 5.0
- id: h5
  start_m: [-2.923, 7.058]
  altitude_m: 5.0
- id: h6
  start_m: [-5.402, 5.402]
  altitude_m: 5.0
- id: h7
  start_m: [-7.058, 2.923]
  altitude_m: 5.0
- id: h8
  start_m: [-7.639, 0.0]
  altitude_m: 5.0
- id: h9
  start_m: [-7.058, -2.923]
  altitude_m: 5.0
- id: h10
  start_m: [-5.402, -5.402]
  altitude_m: 5.0
- id: h11
  start_m: [-2.923, -7.058]
  altitude_m: 5.0
- id: h12
  start_m: [-0.0, -7.639]
  altitude_m: 5.0
- id: h13
  start_m: [2.923, -7.058]
  altitude_m: 5.0
- id: h14
  start_m: [5.402, -5.402]
  altitude_m: 5.0
- id: h15
  start_m: [7.058, -2.923]
  altitude_m: 5.0
groups:
- id: G
  target: T
  agents: [h0, h1, h2, h3, h4, h5, h6, h7, h8, h9, h10, h11, h12, h13, h14, h15]
  topology: ring
phases:
- t_start_s: 0.0
  speed_cap_mps: 3.0
  assignment: given
  formations:
    G:
      type: offsets
      offsets_m:
      - [-7.639, -0.0]
      - [-7.058, -2.923]
      - [-5.402, -5.402]
      - [-2.923, -7.058]
      - [-0.0, -7.639]
      - [2.923, -7.058]
      - [5.402, -5.402]
      - [7.058, -2.923]
      - [7.639, -0.0]
      - [7.058, 2.923]
      - [5.402, 5.402]
      - [2.923, 7.058]
      - [0.0, 7.639]
      - [-2.923, 7.058]
      - [-5.402, 5.402]
      - [-7.058, 2.923]
      frame: world
