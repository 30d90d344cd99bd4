rosbag2_bagfile_information:
  version: 9
  storage_identifier: "mcap"
  duration:
    nanoseconds: 53011398511
  starting_time:
    nanoseconds_since_epoch: 5357601489
  message_count: 47222
  topics_with_message_count:
    - topic_metadata:
        name: "/cam/joint_state"
        type: "sensor_msgs/msg/JointState"
        serialization_format: "cdr"
        offered_qos_profiles:
          - history: "unknown"
            depth: 0
            reliability: "reliable"
            durability: "volatile"
            deadline:
              sec: 9223372036
              nsec: 854775807
            lifespan:
              sec: 9223372036
              nsec: 854775807
            liveliness: "automatic"
            liveliness_lease_duration:
              sec: 9223372036
              nsec: 854775807
            avoid_ros_namespace_conventions: false
        type_description_hash: "RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e"
      message_count: 5170
    - topic_metadata:
        name: "/damper/k"
        type: "std_msgs/msg/Float64"
        serialization_format: "cdr"
        offered_qos_profiles:
          - history: "unknown"
            depth: 0
            reliability: "reliable"
            durability: "volatile"
            deadline:
              sec: 9223372036
              nsec: 854775807
            lifespan:
              sec: 9223372036
              nsec: 854775807
            liveliness: "automatic"
            liveliness_lease_duration:
              sec: 9223372036
              nsec: 854775807
            avoid_ros_namespace_conventions: false
        type_description_hash: "RIHS01_705ba9c3d1a09df43737eb67095534de36fd426c0587779bda2bc51fe790182a"
      message_count: 5301
    - topic_metadata:
        name: "/damper/pressure"
        type: "sensor_msgs/msg/FluidPressure"
        serialization_format: "cdr"
        offered_qos_profiles:
          - history: "unknown"
            depth: 0
            reliability: "reliable"
            durability: "volatile"
            deadline:
              sec: 9223372036
              nsec: 854775807
            lifespan:
              sec: 9223372036
              nsec: 854775807
            liveliness: "automatic"
            liveliness_lease_duration:
              sec: 9223372036
              nsec: 854775807
            avoid_ros_namespace_conventions: false
        type_description_hash: "RIHS01_22dfb2b145a0bd5a31a1ac3882a1b32148b51d9b2f3bab250290d66f3595bc32"
      message_count: 5296
    - topic_metadata:
        name: "/damper/zeta_a"
        type: "std_msgs/msg/Float64"
        serialization_format: "cdr"
        offered_qos_profiles:
          - history: "unknown"
            depth: 0
            reliability: "reliable"
            durability: "volatile"
            deadline:
              sec: 9223372036
              nsec: 854775807
            lifespan:
              sec: 9223372036
              nsec: 854775807
            liveliness: "automatic"
            liveliness_lease_duration:
              sec: 9223372036
              nsec: 854775807
            avoid_ros_namespace_conventions: false
        type_description_hash: "RIHS01_705ba9c3d1a09df43737eb67095534de36fd426c0587779bda2bc51fe790182a"
      message_count: 5293
    - topic_metadata:
        name: "/lvdt/base"
        type: "sensor_msgs/msg/JointState"
        serialization_format: "cdr"
        offered_qos_profiles:
          - history: "unknown"
            depth: 0
            reliability: "reliable"
            durability: "volatile"
            deadline:
              sec: 9223372036
              nsec: 854775807
            lifespan:
              sec: 9223372036
              nsec: 854775807
            liveliness: "automatic"
            liveliness_lease_duration:
              sec: 9223372036
              nsec: 854775807
            avoid_ros_namespace_conventions: false
        type_description_hash: "RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e"
      message_count: 12911
    - topic_metadata:
        name: "/lvdt/sprung"
        type: "sensor_msgs/msg/JointState"
        serialization_format: "cdr"
        offered_qos_profiles:
          - history: "unknown"
            depth: 0
            reliability: "reliable"
            durability: "volatile"
            deadline:
              sec: 9223372036
              nsec: 854775807
            lifespan:
              sec: 9223372036
              nsec: 854775807
            liveliness: "automatic"
            liveliness_lease_duration:
              sec: 9223372036
              nsec: 854775807
            avoid_ros_namespace_conventions: false
        type_description_hash: "RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e"
      message_count: 13217
    - topic_metadata:
        name: "/transmissibility/dwell"
        type: "std_msgs/msg/String"
        serialization_format: "cdr"
        offered_qos_profiles:
          - history: "unknown"
            depth: 0
            reliability: "reliable"
            durability: "volatile"
            deadline:
              sec: 9223372036
              nsec: 854775807
            lifespan:
              sec: 9223372036
              nsec: 854775807
            liveliness: "automatic"
            liveliness_lease_duration:
              sec: 9223372036
              nsec: 854775807
            avoid_ros_namespace_conventions: false
        type_description_hash: "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"
      message_count: 17
    - topic_metadata:
        name: "/transmissibility/point"
        type: "std_msgs/msg/Float64MultiArray"
        serialization_format: "cdr"
        offered_qos_profiles:
          - history: "unknown"
            depth: 0
            reliability: "reliable"
            durability: "volatile"
            deadline:
              sec: 9223372036
              nsec: 854775807
            lifespan:
              sec: 9223372036
              nsec: 854775807
            liveliness: "automatic"
            liveliness_lease_duration:
              sec: 9223372036
              nsec: 854775807
            avoid_ros_namespace_conventions: false
        type_description_hash: "RIHS01_1025ddc6b9552d191f89ef1a8d2f60f3d373e28b283d8891ddcc974e8c55397f"
      message_count: 17
  compression_format: ""
  compression_mode: ""
  relative_file_paths:
    - "sim_sweep_0.mcap"
  files:
    - path: "sim_sweep_0.mcap"
      starting_time:
        nanoseconds_since_epoch: 5357601489
      duration:
        nanoseconds: 53011398511
      message_count: 47222
  custom_data: null
  ros_distro: "jazzy"
