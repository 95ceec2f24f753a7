# Reference node parameters (SI units). Write floats as floats (1.0, not 1): ROS parameters are typed.
# Each window holds N_F poses DT apart (tdcr_core.observation): no parameters, since the
# controllers and the exported models read every window that way.
# "/**/<name>" matches the node in any namespace (the graphs run it in /tdcr).
/**/reference:
  ros__parameters:
    trajectory: O              # R, O, B, T, line (paper's test shapes), a structured family
                               # (circle, lissajous, spiral, star, wave, polygon), structured, random
    csv_file: ""               # user trajectory, columns t,x,y,z,rx,ry,rz (SI); overrides trajectory
    speed: 1.0                 # path speed factor: 1.0 = 23 mm/s (paper 1.0x), 1.7, 2.5
    seed: 0                    # structured / random paths
    duration: 60.0             # [s] path duration of the structured / random paths
    height: 0.76               # [m] plane of the test shapes in tdcr_base
    center: [0.05, 0.0]        # [m] centre of the test shapes in that plane
    size: 0.08                 # [m] letter height, circle diameter, line length
    start_on: controller       # controller: start when a controller is enabled; immediately: first tick
    approach_from_tip: true    # approach the path from the measured tip pose (else the straight pose)
