# Stress scenario (issue 12): 160 hunters start on a 10 x 16 grid with 2.6 m pitch; hunter k is in
# group k mod 8, so grid neighbours belong to different groups and fly off in different directions.
# Each group of 20 encircles its own static target 30 m from the grid centre on a circle of
# 8 m (slots 2.5 m apart), optimal assignment. Speed cap 1.2 m/s. Written by scripts/make_stress_scenarios.py.
name: stress-grid-groups-v1.2
description: 160 hunters on a 2.6 m grid in 8 interleaved groups fly out to 8 circles, 1.2 m/s cap
seed: 1
duration_s: 94.0
targets:
- id: T0
  trajectory:
    type: static
    position_m: [30.0, 0.0]
- id: T1
  trajectory:
    type: static
    position_m: [21.213, 21.213]
- id: T2
  trajectory:
    type: static
    position_m: [0.0, 30.0]
- id: T3
  trajectory:
    type: static
    position_m: [-21.213, 21.213]
- id: T4
  trajectory:
    type: static
    position_m: [-30.0, 0.0]
- id: T5
  trajectory:
    type: static
    position_m: [-21.213, -21.213]
- id: T6
  trajectory:
    type: static
    position_m: [-0.0, -30.0]
- id: T7
  trajectory:
    type: static
    position_m: [21.213, -21.213]
agents:
- id: h0
  start_m: [-11.7, -19.5]
  altitude_m: 5.0
- id: h1
  start_m: [-11.7, -16.9]
  altitude_m: 5.0
- id: h2
  start_m: [-11.7, -14.3]
  altitude_m: 5.0
- id: h3
  start_m: [-11.7, -11.7]
  altitude_m: 5.0
- id: h4
  start_m: [-11.7, -9.1]
  altitude_m: 5.0
- id: h5
  start_m: [-11.7, -6.5]
  altitude_m: 5.0
- id: h6
  start_m: [-11.7, -3.9]
  altitude_m: 5.0
- id: h7
  start_m: [-11.7, -1.3]
  altitude_m: 5.0
- id: h8
  start_m: [-11.7, 1.3]
  altitude_m: 5.0
- id: h9
  start_m: [-11.7, 3.9]
  altitude_m: 5.0
- id: h10
  start_m: [-11.7, 6.5]
  altitude_m: 5.0
- id: h11
  start_m: [-11.7, 9.1]
  altitude_m: 5.0
- id: h12
  start_m: [-11.7, 11.7]
  altitude_m: 5.0
- id: h13
  start_m: [-11.7, 14.3]
  altitude_m: 5.0
- id: h14
  start_m: [-11.7, 16.9]
  altitude_m: 5.0
- id: h15
  start_m: [-11.7, 19.5]
  altitude_m: 5.0
- id: h16
  start_m: [-9.1, -19.5]
  altitude_m: 5.0
- id: h17
  start_m: [-9.1, -16.9]
  altitude_m: 5.0
- id: h18
  start_m: [-9.1, -14.3]
  altitude_m: 5.0
- id: h19
  start_m: [-9.1, -11.7]
  altitude_m: 5.0
- id: h20
  start_m: [-9.1, -9.1]
  altitude_m: 5.0
- id: h21
  start_m: [-9.1, -6.5]
  altitude_m: 5.0
- id: h22
  start_m: [-9.1, -3.9]
  altitude_m: 5.0
- id: h23
  start_m: [-9.1, -1.3]
  altitude_m: 5.0
- id: h24
  start_m: [-9.1, 1.3]
  altitude_m: 5.0
- id: h25
  start_m: [-9.1, 3.9]
  altitude_m: 5.0
- id: h26
  start_m: [-9.1, 6.5]
  altitude_m: 5.0
- id: h27
  start_m: [-9.1, 9.1]
  altitude_m: 5.0
- id: h28
  start_m: [-9.1, 11.7]
  altitude_m: 5.0
- id: h29
  start_m: [-9.1, 14.3]
  altitude_m: 5.0
- id: h30
  start_m: [-9.1, 16.9]
  altitude_m: 5.0
- id: h31
  start_m: [-9.1, 19.5]
  altitude_m: 5.0
- id: h32
  start_m: [-6.5, -19.5]
  altitude_m: 5.0
- id: h33
  start_m: [-6.5, -16.9]
  altitude_m: 5.0
- id: h34
  start_m: [-6.5, -14.3]
  altitude_m: 5.0
- id: h35
  start_m: [-6.5, -11.7]
  altitude_m: 5.0
- id: h36
  start_m: [-6.5, -9.1]
  altitude_m: 5.0
- id: h37
  start_m: [-6.5, -6.5]
  altitude_m: 5.0
- id: h38
  start_m: [-6.5, -3.9]
  altitude_m: 5.0
- id: h39
  start_m: [-6.5, -1.3]
  altitude_m: 5.0
- id: h40
  start_m: [-6.5, 1.3]
  altitude_m: 5.0
- id: h41
  start_m: [-6.5, 3.9]
  altitude_m: 5.0
- id: h42
  start_m: [-6.5, 6.5]
  altitude_m: 5.0
- id: h43
  start_m: [-6.5, 9.1]
  altitude_m: 5.0
- id: h44
  start_m: [-6.5, 11.7]
  altitude_m: 5.0
- id: h45
  start_m: [-6.5, 14.3]
  altitude_m: 5.0
- id: h46
  start_m: [-6.5, 16.9]
  altitude_m: 5.0
- id: h47
  start_m: [-6.5, 19.5]
  altitude_m: 5.0
- id: h48
  start_m: [-3.9, -19.5]
  altitude_m: 5.0
- id: h49
  start_m: [-3.9, -16.9]
  altitude_m: 5.0
- id: h50
  start_m: [-3.9, -14.3]
  altitude_m: 5.0
- id: h51
  start_m: [-3.9, -11.7]
  altitude_m: 5.0
- id: h52
  start_m: [-3.9, -9.1]
  altitude_m: 5.0
- id: h53
  start_m: [-3.9, -6.5]
  altitude_m: 5.0
- id: h54
  start_m: [-3.9, -3.9]
  altitude_m: 5.0
- id: h55
  start_m: [-3.9, -1.3]
  altitude_m: 5.0
- id: h56
  start_m: [-3.9, 1.3]
  altitude_m: 5.0
- id: h57
  start_m: [-3.9, 3.9]
  altitude_m: 5.0
- id: h58
  start_m: [-3.9, 6.5]
  altitude_m: 5.0
- id: h59
  start_m: [-3.9, 9.1]
  altitude_m: 5.0
- id: h60
  start_m: [-3.9, 11.7]
  altitude_m: 5.0
- id: h61
  start_m: [-3.9, 14.3]
  altitude_m: 5.0
- id: h62
  start_m: [-3.9, 16.9]
  altitude_m: 5.0
- id: h63
  start_m: [-3.9, 19.5]
  altitude_m: 5.0
- id: h64
  start_m: [-1.3, -19.5]
  altitude_m: 5.0
- id: h65
  start_m: [-1.3, -16.9]
  altitude_m: 5.0
- id: h66
  start_m: [-1.3, -14.3]
  altitude_m: 5.0
- id: h67
  start_m: [-1.3, -11.7]
  altitude_m: 5.0
- id: h68
  start_m: [-1.3, -9.1]
  altitude_m: 5.0
- id: h69
  start_m: [-1.3, -6.5]
  altitude_m: 5.0
- id: h70
  start_m: [-1.3, -3.9]
  altitude_m: 5.0
- id: h71
  start_m: [-1.3, -1.3]
  altitude_m: 5.0
- id: h72
  start_m: [-1.3, 1.3]
  altitude_m: 5.0
- id: h73
  start_m: [-1.3, 3.9]
  altitude_m: 5.0
- id: h74
  start_m: [-1.3, 6.5]
  altitude_m: 5.0
- id: h75
  start_m: [-1.3, 9.1]
  altitude_m: 5.0
- id: h76
  start_m: [-1.3, 11.7]
  altitude_m: 5.0
- id: h77
  start_m: [-1.3, 14.3]
  altitude_m: 5.0
- id: h78
  start_m: [-1.3, 16.9]
  altitude_m: 5.0
- id: h79
  start_m: [-1.3, 19.5]
  altitude_m: 5.0
- id: h80
  start_m: [1.3, -19.5]
  altitude_m: 5.0
- id: h81
  start_m: [1.3, -16.9]
  altitude_m: 5.0
- id: h82
  start_m: [1.3, -14.3]
  altitude_m: 5.0
- id: h83
  start_m: [1.3, -11.7]
  altitude_m: 5.0
- id: h84
  start_m: [1.3, -9.1]
  altitude_m: 5.0
- id: h85
  start_m: [1.3, -6.5]
  altitude_m: 5.0
- id: h86
  start_m: [1.3, -3.9]
  altitude_m: 5.0
- id: h87
  start_m: [1.3, -1.3]
  altitude_m: 5.0
- id: h88
  start_m: [1.3, 1.3]
  altitude_m: 5.0
- id: h89
  start_m: [1.3, 3.9]
  altitude_m: 5.0
- id: h90
  start_m: [1.3, 6.5]
  altitude_m: 5.0
- id: h91
  start_m: [1.3, 9.1]
  altitude_m: 5.0
- id: h92
  start_m: [1.3, 11.7]
  altitude_m: 5.0
- id: h93
  start_m: [1.3, 14.3]
  altitude_m: 5.0
- id: h94
  start_m: [1.3, 16.9]
  altitude_m: 5.0
- id: h95
  start_m: [1.3, 19.5]
  altitude_m: 5.0
- id: h96
  start_m: [3.9, -19.5]
  altitude_m: 5.0
- id: h97
  start_m: [3.9, -16.9]
  altitude_m: 5.0
- id: h98
  start_m: [3.9, -14.3]
  altitude_m: 5.0
- id: h99
  start_m: [3.9, -11.7]
  altitude_m: 5.0
- id: h100
  start_m: [3.9, -9.1]
  altitude_m: 5.0
- id: h101
  start_m: [3.9, -6.5]
  altitude_m: 5.0
- id: h102
  start_m: [3.9, -3.9]
  altitude_m: 5.0
- id: h103
  start_m: [3.9, -1.3]
  altitude_m: 5.0
- id: h104
  start_m: [3.9, 1.3]
  altitude_m: 5.0
- id: h105
  start_m: [3.9, 3.9]
  altitude_m: 5.0
- id: h106
  start_m: [3.9, 6.5]
  altitude_m: 5.0
- id: h107
  start_m: [3.9, 9.1]
  altitude_m: 5.0
- id: h108
  start_m: [3.9, 11.7]
  altitude_m: 5.0
- id: h109
  start_m: [3.9, 14.3]
  altitude_m: 5.0
- id: h110
  start_m: [3.9, 16.9]
  altitude_m: 5.0
- id: h111
  start_m: [3.9, 19.5]
  altitude_m: 5.0
- id: h112
  start_m: [6.5, -19.5]
  altitude_m: 5.0
- id: h113
  start_m: [6.5, -16.9]
  altitude_m: 5.0
- id: h114
  start_m: [6.5, -14.3]
  altitude_m: 5.0
- id: h115
  start_m: [6.5, -11.7]
  altitude_m: 5.0
- id: h116
  start_m: [6.5, -9.1]
  altitude_m: 5.0
- id: h117
  start_m: [6.5, -6.5]
  altitude_m: 5.0
- id: h118
  start_m: [6.5, -3.9]
  altitude_m: 5.0
- id: h119
  start_m: [6.5, -1.3]
  altitude_m: 5.0
- id: h120
  start_m: [6.5, 1.3]
  altitude_m: 5.0
- id: h121
  start_m: [6.5, 3.9]
  altitude_m: 5.0
- id: h122
  start_m: [6.5, 6.5]
  altitude_m: 5.0
- id: h123
  start_m: [6.5, 9.1]
  altitude_m: 5.0
- id: h124
  start_m: [6.5, 11.7]
  altitude_m: 5.0
- id: h125
  start_m: [6.5, 14.3]
  altitude_m: 5.0
- id: h126
  start_m: [6.5, 16.9]
  altitude_m: 5.0
- id: h127
  start_m: [6.5, 19.5]
  altitude_m: 5.0
- id: h128
  start_m: [9.1, -19.5]
  altitude_m: 5.0
- id: h129
  start_m: [9.1, -16.9]
  altitude_m: 5.0
- id: h130
  start_m: [9.1, -14.3]
  altitude_m: 5.0
- id: h131
  start_m: [9.1, -11.7]
  altitude_m: 5.0
- id: h132
  start_m: [9.1, -9.1]
  altitude_m: 5.0
- id: h133
  start_m: [9.1, -6.5]
  altitude_m: 5.0
- id: h134
  start_m: [9.1, -3.9]
  altitude_m: 5.0
- id: h135
  start_m: [9.1, -1.3]
  altitude_m: 5.0
- id: h136
  start_m: [9.1, 1.3]
  altitude_m: 5.0
- id: h137
  start_m: [9.1, 3.9]
  altitude_m: 5.0
- id: h138
  start_m: [9.1, 6.5]
  altitude_m: 5.0
- id: h139
  start_m: [9.1, 9.1]
  altitude_m: 5.0
- id: h140
  start_m: [9.1, 11.7]
  altitude_m: 5.0
- id: h141
  start_m: [9.1, 14.3]
  altitude_m: 5.0
- id: h142
  start_m: [9.1, 16.9]
  altitude_m: 5.0
- id: h143
  start_m: [9.1, 19.5]
  altitude_m: 5.0
- id: h144
  start_m: [11.7, -19.5]
  altitude_m: 5.0
- id: h145
  start_m: [11.7, -16.9]
  altitude_m: 5.0
- id: h146
  start_m: [11.7, -14.3]
  altitude_m: 5.0
- id: h147
  start_m: [11.7, -11.7]
  altitude_m: 5.0
- id: h148
  start_m: [11.7, -9.1]
  altitude_m: 5.0
- id: h149
  start_m: [11.7, -6.5]
  altitude_m: 5.0
- id: h150
  start_m: [11.7, -3.9]
  altitude_m: 5.0
- id: h151
  start_m: [11.7, -1.3]
  altitude_m: 5.0
- id: h152
  start_m: [11.7, 1.3]
  altitude_m: 5.0
- id: h153
  start_m: [11.7, 3.9]
  altitude_m: 5.0
- id: h154
  start_m: [11.7, 6.5]
  altitude_m: 5.0
- id: h155
  start_m: [11.7, 9.1]
  altitude_m: 5.0
- id: h156
  start_m: [11.7, 11.7]
  altitude_m: 5.0
- id: h157
  start_m: [11.7, 14.3]
  altitude_m: 5.0
- id: h158
  start_m: [11.7, 16.9]
  altitude_m: 5.0
- id: h159
  start_m: [11.7, 19.5]
  altitude_m: 5.0
groups:
- id: G0
  target: T0
  agents: [h0, h8, h16, h24, h32, h40, h48, h56, h64, h72, h80, h88, h96, h104, h112, h120, h128, h136, h144, h152]
  topology: ring
- id: G1
  target: T1
  agents: [h1, h9, h17, h25, h33, h41, h49, h57, h65, h73, h81, h89, h97, h105, h113, h121, h129, h137, h145, h153]
  topology: ring
- id: G2
  target: T2
  agents: [h2, h10, h18, h26, h34, h42, h50, h58, h66, h74, h82, h90, h98, h106, h114, h122, h130, h138, h146, h154]
  topology: ring
- id: G3
  target: T3
  agents: [h3, h11, h19, h27, h35, h43, h51, h59, h67, h75, h83, h91, h99, h107, h115, h123, h131, h139, h147, h155]
  topology: ring
- id: G4
  target: T4
  agents: [h4, h12, h20, h28, h36, h44, h52, h60, h68, h76, h84, h92, h100, h108, h116, h124, h132, h140, h148, h156]
  topology: ring
- id: G5
  target: T5
  agents: [h5, h13, h21, h29, h37, h45, h53, h61, h69, h77, h85, h93, h101, h109, h117, h125, h133, h141, h149, h157]
  topology: ring
- id: G6
  target: T6
  agents: [h6, h14, h22, h30, h38, h46, h54, h62, h70, h78, h86, h94, h102, h110, h118, h126, h134, h142, h150, h158]
  topology: ring
- id: G7
  target: T7
  agents: [h7, h15, h23, h31, h39, h47, h55, h63, h71, h79, h87, h95, h103, h111, h119, h127, h135, h143, h151, h159]
  topology: ring
phases:
- t_start_s: 0.0
  speed_cap_mps: 1.2
  assignment: optimal
  formations:
    G0: {type: circle, radius_m: 8.0}
    G1: {type: circle, radius_m: 8.0}
    G2: {type: circle, radius_m: 8.0}
    G3: {type: circle, radius_m: 8.0}
    G4: {type: circle, radius_m: 8.0}
    G5: {type: circle, radius_m: 8.0}
    G6: {type: circle, radius_m: 8.0}
    G7: {type: circle, radius_m: 8.0}
