# Mocap bridge parameters (SI units). Write floats as floats (0.0, not 0): ROS parameters are typed.
# "/**/<name>" matches the node in any namespace (the graphs run it in /tdcr).
/**/mocap_bridge:
  ros__parameters:
    # Which mocap driver message arrives on mocap/pose:
    #   pose_stamped - geometry_msgs/PoseStamped of one rigid body (vrpn_mocap and most drivers)
    #   rigid_bodies - mocap4r2_msgs/RigidBodies; the body named rigid_body_name is used
    input_adapter: pose_stamped
    rigid_body_name: ""

    # Static transform from the mocap world frame into tdcr_base: p_base = R p_mocap + t
    # (the pose of the mocap world frame expressed in tdcr_base), quaternion [x, y, z, w].
    mocap_to_base:
      translation: [0.0, 0.0, 0.0]
      rotation: [0.0, 0.0, 0.0, 1.0]
    # Pose of the tip frame in the tracked rigid body's frame (identity if the rigid body's
    # origin and axes were defined at the tip).
    body_to_tip:
      translation: [0.0, 0.0, 0.0]
      rotation: [0.0, 0.0, 0.0, 1.0]

    mocap_latency: 0.0        # [s] subtracted from every sample stamp (known capture-to-stamp delay)
    max_gap: 0.025            # [s] longest gap between two samples a tick may be interpolated across
    decision_timeout: 0.035   # [s] after a tick, stop waiting for a later sample: no pose (stale); max_gap + 10 ms of transport
    max_speed: 1.0            # [m/s] faster apparent tip motion is a jump (sample rejected)
    max_angular_speed: 10.0   # [rad/s] faster apparent rotation is a jump
    jump_position_tolerance: 0.002   # [m] added to max_speed * dt (noise, bunched stamps)
    jump_angle_tolerance: 0.02       # [rad] added to max_angular_speed * dt
    reacquire_samples: 5      # consistent jump-rejected samples in a row that replace the track
    buffer_duration: 1.0      # [s] history of accepted samples kept

    diagnostics_period: 1.0   # [s] /diagnostics period (also published on every state change)
