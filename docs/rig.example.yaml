# Example rig: a dvrk_drake.scenario.DvrkScenario, loaded with `load_scenario("docs/rig.example.yaml")`.
# Every key is optional; the defaults live in the dataclasses, and unknown keys or wrong types are errors
# naming the field. The `scenario:` block of a `dvrk-sf real` config (docs/lab.example.yaml) is this same
# block. Replace `driver: !CrtkDriver {...}` by `driver: !SimulatedDriver {mode: multibody}` and the same
# diagram runs in simulation.
#
# As written it talks to two fake arms on loopback. Start them first, in two terminals:
#   dvrk-sf fake-dvrk --arm PSM1 --client 127.0.0.1:48051 --port 48061 --initial 0 0 0.12 0 0 0
#   dvrk-sf fake-dvrk --arm ECM  --client 127.0.0.1:48053 --port 48063 --initial 0 0 0.12 0
#
# On a real dVRK: load sawSocketStreamer for each arm (its ip/port = this machine and `port` below;
# `streamer_address` = the dVRK host and the port its streamer sends from), register the RCMs in the
# world frame (plant.psm_mount, plant.ecm_mount), calibrate the camera, and set bind_address to the
# interface the dVRK's streamer reaches.

driver: !CrtkDriver
  # port: the client port the streamer sends to; streamer_address: where it sends from, the arm's only peer
  psm: {name: PSM1, port: 48051, streamer_address: "127.0.0.1:48061"}
  ecm: {name: ECM, port: 48053, streamer_address: "127.0.0.1:48063"}
  # A second PSM: uncomment this line and plant.psm2_mount below (a PSM2 needs both), and start its fake:
  #   dvrk-sf fake-dvrk --arm PSM2 --client 127.0.0.1:48052 --port 48062 --initial 0 0 0.12 0 0 0
  # psm2: {name: PSM2, port: 48052, streamer_address: "127.0.0.1:48062"}
  bind_address: 127.0.0.1             # loopback only unless you name an interface
  transport: socket-streamer          # or rosbridge (needs the 'ros' extra)
  servo_period: 0.01                  # s, servo_jp rate (100 Hz)
  connect_timeout: 5.0                # s: no valid measurement of an arm this long after the first tick stops the run
  video: {source: "0"}                # device index, video file or stream URL (when camera.enabled)
timing:
  control_period: 0.1                 # s per control step (IK, safety filter, policy)
  measurement_timeout: 0.1            # s, older measurements hold the safety filter and the station
camera:
  enabled: false                      # true for the ECM tasks and psm_grasp.gauze_source: camera
  width: 640
  height: 480
plant:
  # World poses of the RCMs (the lab's registration); these are the simulated scene's.
  psm_mount: {xyz: [0.5071, 0.0736, 0.8524], rpy_deg: [0.0, 0.0, -110.0]}
  ecm_mount: {xyz: [0.415, 0.0, 0.916], rpy_deg: [-30.0, 0.0, 90.0]}
  # psm2_mount: {xyz: [0.5071, -0.0736, 0.8524], rpy_deg: [0.0, 0.0, -70.0]}   # SurRoL's bimanual PSM2
safety:                               # the IK's and the safety filter's caps; these are the defaults
  cartesian_speed_max: 0.1            # m/s of the PSM control point
  psm_insertion_floor: 0.0606         # m, the RCM rule (45 mm past the cannula); deeper only
  ik_max_joint_step: [0.2, 0.2, 0.02, 0.6, 0.6, 0.6]
