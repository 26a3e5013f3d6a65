# dVRK Classic kinematics as data (public sources of every table and rule: docs/sources.md).
# Convention: modified (Craig) DH, T(i-1 -> i) = Rx(alpha) Tx(a) Rz(theta) Tz(d);
# revolute: theta = theta_dh + offset + q, prismatic: d = d_dh + offset + q.
# DH frame 0 is the RCM (no base offset). pi/2 is written exactly; cisst keeps offsets as 1.5708
# (differs from dVRK by <= 3.7e-6 rad).
# Joint limits are those of the dVRK's PSM.json / ECM.json, not the URDF ones.

psm:
  description: PSM Classic + Large Needle Driver 400006 (PSM.json rows 1-3, LARGE_NEEDLE_DRIVER_400006.json rows 4-6)
  joints:
    - {name: yaw,         type: revolute,  alpha:  1.5707963267948966, a: 0.0,    theta: 0.0, d: 0.0,    offset:  1.5707963267948966, lower: -1.588,    upper: 1.588}
    - {name: pitch,       type: revolute,  alpha: -1.5707963267948966, a: 0.0,    theta: 0.0, d: 0.0,    offset: -1.5707963267948966, lower: -0.925025, upper: 0.925025}
    - {name: insertion,   type: prismatic, alpha:  1.5707963267948966, a: 0.0,    theta: 0.0, d: 0.0,    offset: -0.4318,             lower: 0.0,       upper: 0.24}
    - {name: roll,        type: revolute,  alpha:  0.0,                a: 0.0,    theta: 0.0, d: 0.4162, offset: 0.0,                 lower: -4.53786,  upper: 4.53786}
    - {name: wrist_pitch, type: revolute,  alpha: -1.5707963267948966, a: 0.0,    theta: 0.0, d: 0.0,    offset: -1.5707963267948966, lower: -1.39626,  upper: 1.39626}
    - {name: wrist_yaw,   type: revolute,  alpha: -1.5707963267948966, a: 0.0091, theta: 0.0, d: 0.0,    offset: -1.5707963267948966, lower: -1.39626,  upper: 1.39626}
  jaw: {name: jaw, lower: -0.698132, upper: 1.39626}
  # Pure rotation "to match ISI convention"; control point = origin of DH frame 6 (wrist-yaw point).
  tooltip:
    - [0.0, -1.0, 0.0, 0.0]
    - [0.0,  0.0, 1.0, 0.0]
    - [-1.0, 0.0, 0.0, 0.0]
    - [0.0,  0.0, 0.0, 1.0]
  jaw_tip_offset: 0.0102          # m along +z_tip from the control point to the jaw tip
  rules:
    min_goal_distance_from_rcm: 0.001    # IK fails closer than this ("too close to RCM")
    safe_distance_from_rcm: 0.045        # SafeDistanceFromRCM: frame-4 distance floor -> q3 >= 0.0606
    safe_distance_from_rcm_buffer: 0.002 # Cartesian control allowed while frame-4 distance >= 0.043
  move_jp:                               # Reflexxes limits per joint (last 4 are actuator-space in dVRK)
    velocity_max: [1.5707963267948966, 1.5707963267948966, 0.2, 18.84955592153876, 18.84955592153876, 18.84955592153876]
    acceleration_max: [1.5707963267948966, 1.5707963267948966, 0.2, 12.566370614359172, 12.566370614359172, 12.566370614359172]
    jaw_velocity_max: 18.84955592153876
    jaw_acceleration_max: 12.566370614359172
    goal_tolerance: 0.05235987755982989  # 3 deg
  # PID tracking-error tolerances (actuator space: yaw, pitch, insertion, disc_1..4); exceeding one -> FAULT
  pid_tracking_error_tolerance: [0.5, 0.5, 0.05, 0.6, 0.6, 0.6, 0.6]
  effort_max: [3.316, 3.316, 9.878, 0.33, 0.25, 0.20, 0.16]  # 6 joints + jaw
  # Last-4-actuator -> joint coupling of tools 400006/420006, rows/columns (roll, wrist pitch, wrist yaw, jaw)
  # (the tool JSON); the PID tolerances above are in actuator space.
  tool_coupling:
    - [-1.5632,  0.0,     0.0,    0.0]
    - [ 0.0,     1.0186,  0.0,    0.0]
    - [ 0.0,    -0.8306,  0.6089, 0.6089]
    - [ 0.0,     0.0,    -1.2177, 1.2177]
  home: [0.0, 0.0, 0.12, 0.0, 0.0, 0.0]

ecm:
  description: ECM Classic (ECM.json), straight scope
  joints:
    - {name: yaw,       type: revolute,  alpha:  1.5707963267948966, a: 0.0, theta: 0.0, d: 0.0,    offset:  1.5707963267948966, lower: -1.5708,  upper: 1.5708}
    - {name: pitch,     type: revolute,  alpha: -1.5707963267948966, a: 0.0, theta: 0.0, d: 0.0,    offset: -1.5707963267948966, lower: -0.76794, upper: 1.1344}
    - {name: insertion, type: prismatic, alpha:  1.5707963267948966, a: 0.0, theta: 0.0, d: 0.0,    offset: -0.3822,             lower: 0.0,      upper: 0.255}
    - {name: roll,      type: revolute,  alpha:  0.0,                a: 0.0, theta: 0.0, d: 0.3829, offset: 0.0,                 lower: -1.552,   upper: 1.552}
  # Straight scope (Classic/Si SD/HD STRAIGHT): Rz(-90 deg), no translation.
  tooltip:
    - [0.0,  1.0, 0.0, 0.0]
    - [-1.0, 0.0, 0.0, 0.0]
    - [0.0,  0.0, 1.0, 0.0]
    - [0.0,  0.0, 0.0, 1.0]
  rules:
    min_goal_distance_from_rcm: 0.0001   # IK fails closer than 0.1 mm
    insertion_min: 0.040                 # dVRK wrapper forces q3 >= 40 mm
  move_jp:
    velocity_max: [0.5235987755982988, 0.5235987755982988, 0.06, 0.5235987755982988]
    acceleration_max: [1.5707963267948966, 1.5707963267948966, 0.06, 1.5707963267948966]
    goal_tolerance: 0.05235987755982989
  pid_tracking_error_tolerance: [0.6, 0.6, 0.03, 0.25]
  effort_max: [26.93, 26.93, 80.66, 0.877]
  home: [0.0, 0.0, 0.12, 0.0]
