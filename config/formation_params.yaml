# Node-keyed ROS 2 parameter file for a formation run (paper scenario), e.g. per robot:
#
#   ros2 run formation_control formation_robot --ros-args -r __ns:=/robot_1 \
#       --params-file config/formation_params.yaml
#
# Node names: /<robot>/plant and /<robot>/controller (one formation_robot process per
# robot, in the robot's namespace), /formation_exosystem, /formation_supervisor,
# /formation_visualizer, /formation_recorder.  "/**" applies to every node.  Paths are
# relative to the directory the process starts in (here: the repository root).
# Every parameter is read-only once the node runs (`ros2 param set` is refused);
# `ros2 run formation_control <executable> --help` lists them.
/**:
  ros__parameters:
    scenario: config/paper_scenario.yaml
    mode: lockstep
    rate: 0.0               # 0 = the scenario's controller.rate
    expect_recorder: false
    expect_visualizer: false  # true when formation_visualizer runs too
    use_sim_time: true      # lockstep: the supervisor's /clock
/robot_1/plant:
  ros__parameters:
    stale_age: 0.04         # realtime only: an edge older than this [s] is stale
/robot_1/controller:
  ros__parameters:
    stale_age: 0.04
/formation_exosystem:
  ros__parameters:
    window: 200
/formation_supervisor:
  ros__parameters:
    use_sim_time: false     # the supervisor makes /clock
    duration: 0.0           # 0 = the scenario's schedule.duration
    linger: 0.5
