# Stress scenario (issue 12): two lines of 8 hunters 20 m apart (hunters 2.5 m apart in a
# line) fly through each other: each to the mirror slot in the other line, 8 exact head-on pairs side
# by side. Speed cap 1.2 m/s. Written by scripts/make_stress_scenarios.py.
name: stress-head-on-lines-v1.2
description: two lines of 8 pass through each other head-on, 1.2 m/s cap
seed: 1
duration_s: 45.0
targets:
- id: T
  trajectory:
    type: static
    position_m: [0.0, 0.0]
agents:
- id: h0
  start_m: [-10.0, -8.75]
  altitude_m: 5.0
- id: h1
  start_m: [-10.0, -6.25]
  altitude_m: 5.0
- id: h2
  start_m: [-10.0, -3.75]
  altitude_m: 5.0
- id: h3
  start_m: [-10.0, -1.25]
  altitude_m: 5.0
- id: h4
  start_m: [-10.0, 1.25]
  altitude_m: 5.0
- id: h5
  start_m: [-10.0, 3.75]
  altitude_m: 5.0
- id: h6
  start_m: [-10.0, 6.25]
  altitude_m: 5.0
- id: h7
  start_m: [-10.0, 8.75]
  altitude_m: 5.0
- id: h8
  start_m: [10.0, -8.75]
  altitude_m: 5.0
- id: h9
  start_m: [10.0, -6.25]
  altitude_m: 5.0
- id: h10
  start_m: [10.0, -3.75]
  altitude_m: 5.0
- id: h11
  start_m: [10.0, -1.25]
  altitude_m: 5.0
- id: h12
  start_m: [10.0, 1.25]
  altitude_m: 5.0
- id: h13
  start_m: [10.0, 3.75]
  altitude_m: 5.0
- id: h14
  start_m: [10.0, 6.25]
  altitude_m: 5.0
- id: h15
  start_m: [10.0, 8.75]
  altitude_m: 5.0
groups:
- id: S
  target: T
  agents: [h0, h1, h2, h3, h4, h5, h6, h7]
  topology: ring
- id: N
  target: T
  agents: [h8, h9, h10, h11, h12, h13, h14, h15]
  topology: ring
phases:
- t_start_s: 0.0
  speed_cap_mps: 1.2
  assignment: given
  formations:
    S:
      type: offsets
      offsets_m:
      - [10.0, -8.75]
      - [10.0, -6.25]
      - [10.0, -3.75]
      - [10.0, -1.25]
      - [10.0, 1.25]
      - [10.0, 3.75]
      - [10.0, 6.25]
      - [10.0, 8.75]
      frame: world
    N:
      type: offsets
      offsets_m:
      - [-10.0, -8.75]
      - [-10.0, -6.25]
      - [-10.0, -3.75]
      - [-10.0, -1.25]
      - [-10.0, 1.25]
      - [-10.0, 3.75]
      - [-10.0, 6.25]
      - [-10.0, 8.75]
      frame: world
