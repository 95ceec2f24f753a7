# Driver node parameters (SI units). Write floats as floats (0.0, not 0): ROS parameters are typed.
# Read once at start (read-only): a bad value ends the process before any backend connects.
# "/**/<name>" matches the node in any namespace (the graphs run it in /tdcr).
/**/driver:
  ros__parameters:
    backend: sim              # sim: MuJoCo robot in this process; plc: motor PLC over Modbus/TCP
    rate: 50.0                # [Hz] tick rate; the simulated robot runs at 50 Hz only
    command_timeout: 0.1      # [s] no fresh motor_command for longer -> zero velocity (watchdog)
    u_max: 0.012566370614359173  # [m/s] U_MAX (4*pi mm/s, tdcr_core.observation); a robot may need less, never more
    constraint_mode: rescale  # rescale (keeps zero net extension exactly) or clip (paper's literal clip)
    autostart: false          # true: configure and activate at start (demos); false: wait for lifecycle requests

    # backend: plc
    plc_registers: ""         # register map YAML; empty: tdcr_core's config/plc_registers.yaml
    plc_host: ""              # empty: connection.host of the register map
    plc_port: 0               # 0: connection.port of the register map

    # backend: sim
    plant_config: ""          # plant YAML; empty: tdcr_sim's config/plant.yaml
    payload: 0.0              # [kg] tip payload (the paper's robust-control case uses 0.1)
    day: 0                    # parameter drift of day N (0 = nominal robot)
    seed: 0                   # noise seed of encoders and mocap
    mocap: true               # publish simulated motion capture on mocap/pose
    mocap_rate: 0.0           # [Hz] camera frame rate; 0: mocap.rate of the plant YAML (120 Hz by default)
    mocap_frame: mocap        # frame_id of mocap/pose (mocap world frame)
