# Example configuration of `dvrk-sf real` (diagrams.real.RealConfig). Every key is optional; the
# defaults live in the dataclasses. Unknown keys and wrong types are errors naming the field.
# `scenario` is a dvrk_drake.scenario.DvrkScenario, the same block as docs/rig.example.yaml: replace
# `driver: !CrtkDriver {...}` by `driver: !SimulatedDriver {}` and the same protocol runs in simulation.
#
# As written it talks to two fake arms on loopback. Start them first, in two terminals:
#   dvrk-sf fake-dvrk --arm PSM1 --client 127.0.0.1:48051 --port 48061 --initial 0 0 0.12 0 0 0
#   dvrk-sf fake-dvrk --arm ECM  --client 127.0.0.1:48053 --port 48063 --initial 0 0 0.12 0
# then:  dvrk-sf real --config docs/lab.example.yaml psm-reach-grasp
#
# On a real dVRK: load sawSocketStreamer for each arm (manager-socket-streamer-PSM1.json; its streamer
# config's ip/port = this machine and the port below; streamer_address = the dVRK host and the port its
# streamer sends from), register the RCMs in the world frame (plant.psm_mount,
# plant.ecm_mount), calibrate the camera (fov_y, and ecm_localize.image_jacobian), tune the HSV windows on the
# real gauze and label, and set bind_address to the interface the dVRK's streamer reaches.

scenario:                             # the rig: the same block as docs/rig.example.yaml
  driver: !CrtkDriver
    # port: the client port the streamer sends to; streamer_address: where it sends from, the arm's only peer
    psm: {name: PSM1, port: 48051, streamer_address: "127.0.0.1:48061"}
    ecm: {name: ECM, port: 48053, streamer_address: "127.0.0.1:48063"}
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
  safety:                               # the IK's and the safety filter's caps; these are the defaults
    cartesian_speed_max: 0.1            # m/s of the PSM control point
    psm_insertion_floor: 0.0606         # m, the RCM rule (45 mm past the cannula); deeper only
    ik_max_joint_step: [0.2, 0.2, 0.02, 0.6, 0.6, 0.6]

policy:
  kind: oracle                          # oracle | sf-gpi
  checkpoint: ""                        # sf-gpi: e.g. psm.pt from `dvrk-sf pretrain` (relative to this file)
  learn_online: true

seed: 0
realtime_rate: 1.0
run_root: runs/real

psm_grasp:                              # psm-reach-grasp (C.3, Fig. 9)
  gauze_count: 8
  attempts: 6
  max_steps: 200
  success_threshold: 0.003              # m, jaw tip to gauze centre
  grasp_distance: 0.003                 # m, tip inside this: open then close the jaw
  gauze_source: planned                 # planned | operator | camera
  gauze_z: 0.6823                       # m, world height of the gauze centre
  gauze_area: [0.517, 0.583, -0.0675, 0.0675]   # x_min, x_max, y_min, y_max (m) for 'planned'
  start_tip_xyz: [0.55, 0.0, 0.745]

ecm_localize:                           # ecm-localize (C.3, Fig. 10)
  trials: 10
  max_steps: 150
  success_threshold: 25.0               # px
  start_offset: 0.1                     # rad, random yaw/pitch offset at each trial start

ecm_track:                              # ecm-track-tool (C.3, Fig. 11)
  runs: 3
  steps: 800
  detector: {hsv_lower: [100, 120, 70], hsv_upper: [130, 255, 255], min_area: 20.0, open_kernel: 3}
