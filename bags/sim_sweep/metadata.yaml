rosbag2_bagfile_information:
  version: 9
  storage_identifier: "mcap"
  duration:
    nanoseconds: 63574000000
  starting_time:
    nanoseconds_since_epoch: 6531000000
  message_count: 54035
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
        type_description_hash: ""
      message_count: 6365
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
        type_description_hash: ""
      message_count: 6195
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
        type_description_hash: ""
      message_count: 6193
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
        type_description_hash: ""
      message_count: 6188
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
        type_description_hash: ""
      message_count: 14459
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
        type_description_hash: ""
      message_count: 14601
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
        type_description_hash: ""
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
        type_description_hash: ""
      message_count: 17
  compression_format: ""
  compression_mode: ""
  relative_file_paths:
    - "sim_sweep_0.mcap"
  files:
    - path: "sim_sweep_0.mcap"
      starting_time:
        nanoseconds_since_epoch: 6531000000
      duration:
        nanoseconds: 63574000000
      message_count: 54035
  custom_data: null
  ros_distro: "jazzy"
