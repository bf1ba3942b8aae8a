# Stress scenario (issue 12): 64 hunters on a circle of radius 30.56 m (about 3 m apart), each sent to
# the antipodal slot with the given assignment, so every path runs through the centre at once.
# Speed cap 3.0 m/s. Written by scripts/make_stress_scenarios.py.
name: stress-antipodal-64-v3
description: 64 hunters on a circle of 30.6 m, each to the antipodal slot, 3.0 m/s cap
seed: 1
duration_s: 51.0
targets:
- id: T
  trajectory:
    type: static
    position_m: [0.0, 0.0]
agents:
- id: h0
  start_m: [30.558, 0.0]
  altitude_m: 5.0
- id: h1
  start_m: [30.411, 2.995]
  altitude_m: 5.0
- id: h2
  start_m: [29.971, 5.962]
  altitude_m: 5.0
- id: h3
  start_m: [29.242, 8.87]
  altitude_m: 5.0
- id: h4
  start_m: [28.232, 11.694]
  altitude_m: 5.0
- id: h5
  start_m: [26.95, 14.405]
  altitude_m: 5.0
- id: h6
  start_m: [25.408, 16.977]
  altitude_m: 5.0
- id: h7
  start_m: [23.621, 19.386]
  altitude_m: 5.0
- id: h8
  start_m: [21.608, 21.608]
  altitude_m: 5.0
- id: h9
  start_m: [19.386, 23.621]
  altitude_m: 5.0
- id: h10
  start_m: [16.977, 25.408]
  altitude_m: 5.0
- id: h11
  start_m: [14.405, 26.95]
  altitude_m: 5.0
- id: h12
  start_m: [11.694, 28.232]
  altitude_m: 5.0
- id: h13
  start_m: [8.87, 29.242]
  altitude_m: 5.0
- id: h14
  start_m: [5.962, 29.971]
  altitude_m: 5.0
- id: h15
  start_m: [2.995, 30.411]
  altitude_m: 5.0
- id: h16
  start_m: [0.0, 30.558]
  altitude_m: 5.0
- id: h17
  start_m: [-2.995, 30.411]
  altitude_m: 5.0
- id: h18
  start_m: [-5.962, 29.971]
  altitude_m: 5.0
- id: h19
  start_m: [-8.87, 29.242]
  altitude_m: 5.0
- id: h20
  start_m: [-11.694, 28.232]
  altitude_m: 5.0
- id: h21
  start_m: [-14.405, 26.95]
  altitude_m: 5.0
- id: h22
  start_m: [-16.977, 25.408]
  altitude_m: 5.0
- id: h23
  start_m: [-19.386, 23.621]
  altitude_m: 5.0
- id: h24
  start_m: [-21.608, 21.608]
  altitude_m: 5.0
- id: h25
  start_m: [-23.621, 19.386]
  altitude_m: 5.0
- id: h26
  start_m: [-25.408, 16.977]
  altitude_m: 5.0
- id: h27
  start_m: [-26.95, 14.405]
  altitude_m: 5.0
- id: h28
  start_m: [-28.232, 11.694]
  altitude_m: 5.0
- id: h29
  start_m: [-29.242, 8.87]
  altitude_m: 5.0
- id: h30
  start_m: [-29.971, 5.962]
  altitude_m: 5.0
- id: h31
  start_m: [-30.411, 2.995]
  altitude_m: 5.0
- id: h32
  start_m: [-30.558, 0.0]
  altitude_m: 5.0
- id: h33
  start_m: [-30.411, -2.995]
  altitude_m: 5.0
- id: h34
  start_m: [-29.971, -5.962]
  altitude_m: 5.0
- id: h35
  start_m: [-29.242, -8.87]
  altitude_m: 5.0
- id: h36
  start_m: [-28.232, -11.694]
  altitude_m: 5.0
- id: h37
  start_m: [-26.95, -14.405]
  altitude_m: 5.0
- id: h38
  start_m: [-25.408, -16.977]
  altitude_m: 5.0
- id: h39
  start_m: [-23.621, -19.386]
  altitude_m: 5.0
- id: h40
  start_m: [-21.608, -21.608]
  altitude_m: 5.0
- id: h41
  start_m: [-19.386, -23.621]
  altitude_m: 5.0
- id: h42
  start_m: [-16.977, -25.408]
  altitude_m: 5.0
- id: h43
  start_m: [-14.405, -26.95]
  altitude_m: 5.0
- id: h44
  start_m: [-11.694, -28.232]
  altitude_m: 5.0
- id: h45
  start_m: [-8.87, -29.242]
  altitude_m: 5.0
- id: h46
  start_m: [-5.962, -29.971]
  altitude_m: 5.0
- id: h47
  start_m: [-2.995, -30.411]
  altitude_m: 5.0
- id: h48
  start_m: [-0.0, -30.558]
  altitude_m: 5.0
- id: h49
  start_m: [2.995, -30.411]
  altitude_m: 5.0
- id: h50
  start_m: [5.962, -29.971]
  altitude_m: 5.0
- id: h51
  start_m: [8.87, -29.242]
  altitude_m: 5.0
- id: h52
  start_m: [11.694, -28.232]
  altitude_m: 5.0
- id: h53
  start_m: [14.405, -26.95]
  altitude_m: 5.0
- id: h54
  start_m: [16.977, -25.408]
  altitude_m: 5.0
- id: h55
  start_m: [19.386, -23.621]
  altitude_m: 5.0
- id: h56
  start_m: [21.608, -21.608]
  altitude_m: 5.0
- id: h57
  start_m: [23.621, -19.386]
  altitude_m: 5.0
- id: h58
  start_m: [25.408, -16.977]
  altitude_m: 5.0
- id: h59
  start_m: [26.95, -14.405]
  altitude_m: 5.0
- id: h60
  start_m: [28.232, -11.694]
  altitude_m: 5.0
- id: h61
  start_m: [29.242, -8.87]
  altitude_m: 5.0
- id: h62
  start_m: [29.971, -5.962]
  altitude_m: 5.0
- id: h63
  start_m: [30.411, -2.995]
  altitude_m: 5.0
groups:
- id: G
  target: T
  agents: [h0, h1, h2, h3, h4, h5, h6, h7, h8, h9, h10, h11, h12, h13, h14, h15, h16, h17, h18, h19, h20, h21, h22, h23, h24, h25, h26,
    h27, h28, h29, h30, h31, h32, h33, h34, h35, h36, h37, h38, h39, h40, h41, h42, h43, h44, h45, h46, h47, h48, h49, h50, h51, h52,
    h53, h54, h55, h56, h57, h58, h59, h60, h61, h62, h63]
  topology: ring
phases:
- t_start_s: 0.0
  speed_cap_mps: 3.0
  assignment: given
  formations:
    G:
      type: offsets
      offsets_m:
      - [-30.558, -0.0]
      - [-30.411, -2.995]
      - [-29.971, -5.962]
      - [-29.242, -8.87]
      - [-28.232, -11.694]
      - [-26.95, -14.405]
      - [-25.408, -16.977]
      - [-23.621, -19.386]
      - [-21.608, -21.608]
      - [-19.386, -23.621]
      - [-16.977, -25.408]
      - [-14.405, -26.95]
      - [-11.694, -28.232]
      - [-8.87, -29.242]
      - [-5.962, -29.971]
      - [-2.995, -30.411]
      - [-0.0, -30.558]
      - [2.995, -30.411]
      - [5.962, -29.971]
      - [8.87, -29.242]
      - [11.694, -28.232]
      - [14.405, -26.95]
      - [16.977, -25.408]
      - [19.386, -23.621]
      - [21.608, -21.608]
      - [23.621, -19.386]
      - [25.408, -16.977]
      - [26.95, -14.405]
      - [28.232, -11.694]
      - [29.242, -8.87]
      - [29.971, -5.962]
      - [30.411, -2.995]
      - [30.558, -0.0]
      - [30.411, 2.995]
      - [29.971, 5.962]
      - [29.242, 8.87]
      - [28.232, 11.694]
      - [26.95, 14.405]
      - [25.408, 16.977]
      - [23.621, 19.386]
      - [21.608, 21.608]
      - [19.386, 23.621]
      - [16.977, 25.408]
      - [14.405, 26.95]
      - [11.694, 28.232]
      - [8.87, 29.242]
      - [5.962, 29.971]
      - [2.995, 30.411]
      - [0.0, 30.558]
      - [-2.995, 30.411]
      - [-5.962, 29.971]
      - [-8.87, 29.242]
      - [-11.694, 28.232]
      - [-14.405, 26.95]
      - [-16.977, 25.408]
      - [-19.386, 23.621]
      - [-21.608, 21.608]
      - [-23.621, 19.386]
      - [-25.408, 16.977]
      - [-26.95, 14.405]
      - [-28.232, 11.694]
      - [-29.242, 8.87]
      - [-29.971, 5.962]
      - [-30.411, 2.995]
      frame: world
