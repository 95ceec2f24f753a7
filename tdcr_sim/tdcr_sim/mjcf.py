"""MJCF model of the three-section tendon-driven continuum robot.

The backbone is a chain of rigid links; each link carries a spacer disk at its distal end and
bends about two orthogonal hinges at its base (elastic, damped). Every tendon is two MuJoCo
tendons over the same routing (motor spool, base hole, every disk up to its section's end):

- ``cable_i`` runs from the motor spool (a carriage on a slide joint below the base, the
  motor's reflected inertia) through the base hole and every disk up to the end of its
  section. Its pull-only spring (deadband spring length) is the series compliance of tendon
  and transmission, so motor length and effective tendon length differ under load.
- ``route_i`` is the part that slides through the disks (base hole to section end). Its
  frictionloss is the routing friction, which therefore acts on the tendon sliding through
  the disks and not on the stretching of the cable.

Each motor is a stiff position loop on the integrated velocity command (``general`` actuator
on the spool joint with ``dyntype="integrator"``: ``act`` is the commanded length, force
``kp * (act - l) - kd * v``), which makes the motor velocity follow the command with a lag
of about ``kd / kp`` and lets the tendon load the motor (following error ``T / kp``); the
force limit is the stall force. Distal tendons pass through the proximal sections. A payload
body sits above the tip disk.

``simulation.tendon_model`` chooses how a tendon's length follows the joints:

- ``fixed``: a MuJoCo fixed tendon, the length linear in the joint angles. The chord between
  the holes of two neighbouring disks, the upper one turned by a small rotation (bx, by) about
  the hinge at the lower one, is ``L + r sin(a) bx - r cos(a) by`` with no second-order term,
  so the routing of a constant-curvature bend is linear (within 0.1 mm of the exact chords at
  up to 1 rad of bending per section); the spool segment is linear in the spool joint. Lengths
  are measured from the straight rest pose (0 there).
- ``spatial``: MuJoCo spatial tendons through sites at the spool, the base hole and every disk
  hole: the exact chords, at about the same cost under MuJoCo 4.2.
"""

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Layout:
    """Names and nominal numbers that the plant needs to address the compiled model."""

    links_per_section: int
    link_lengths: tuple  # length of every link [m], proximal first
    tendon_section: tuple  # section index of each of the 9 tendons
    tendon_angle: tuple  # routing angle [rad] of each tendon
    cable_path_length: tuple  # geometric cable length at the straight rest pose, spools at zero [m]
    cable_rest_length: tuple  # the same as the compiled model measures it (0 for fixed tendons) [m]

    @property
    def n_links(self):
        """Number of links of the whole backbone."""
        return len(self.link_lengths)

    def last_link(self, tendon):
        """1-based index of the link whose disk terminates the tendon."""
        return (self.tendon_section[tendon] + 1) * self.links_per_section


TENDON_MODELS = ("fixed", "spatial")


def layout(config):
    """The Layout of a PlantConfig (or its nested dict); ValueError for an impossible geometry."""
    geometry = config["geometry"]
    model = config["simulation"]["tendon_model"]
    if model not in TENDON_MODELS:
        raise ValueError(f"simulation.tendon_model must be one of {', '.join(TENDON_MODELS)}, got {model!r}")
    lengths = np.asarray(geometry["section_lengths"], float)
    angles = np.deg2rad(np.asarray(geometry["tendon_angles_deg"], float))
    per_section = int(geometry["links_per_section"])
    if lengths.shape != (3,) or not np.all(lengths > 0):
        raise ValueError(f"section_lengths must be 3 positive lengths [m], got {geometry['section_lengths']}")
    if angles.shape != (3, 3):
        raise ValueError("tendon_angles_deg must be 3 x 3 (section x tendon)")
    if per_section < 1:
        raise ValueError("links_per_section must be at least 1")
    link_lengths = tuple(float(length / per_section) for length in lengths for _ in range(per_section))
    sections = tuple(t // 3 for t in range(9))
    path = tuple(float(geometry["base_to_motor"]) + float(lengths[: k + 1].sum()) for k in sections)
    rest = path if model == "spatial" else (0.0,) * 9
    return Layout(per_section, link_lengths, sections, tuple(float(a) for a in angles.ravel()), path, rest)


def _vec(values):
    return " ".join(f"{float(v):.9g}" for v in values)


def _site(name, position):
    return f'<site name="{name}" pos="{_vec(position)}"/>'


def build_mjcf(config, payload_mass=0.0):
    """MJCF XML string of the robot described by a PlantConfig (or its nested dict)."""
    if not np.isfinite(payload_mass) or payload_mass < 0:
        raise ValueError(f"payload mass must be a finite non-negative number [kg], got {payload_mass}")
    geo, bone, trans = config["geometry"], config["backbone"], config["transmission"]
    fric, motor, sim, load = config["friction"], config["motor"], config["simulation"], config["payload"]
    lay = layout(config)
    radius = float(geo["routing_radius"])
    link_mass = float(geo["backbone_mass"]) / lay.n_links
    disk_r = float(geo["disk_radius"])
    disk_inertia = (link_mass * disk_r**2 / 4, link_mass * disk_r**2 / 4, link_mass * disk_r**2 / 2)
    joint_range = np.deg2rad(bone["joint_range_deg"])

    def hole(tendon, z):
        angle = lay.tendon_angle[tendon]
        return (radius * np.cos(angle), radius * np.sin(angle), z)

    world = [_site(f"hole_{t}", hole(t, 0.0)) for t in range(9)]
    for t in range(9):
        x, y, _ = hole(t, 0.0)
        world.append(
            f'<body name="spool_{t}" pos="{_vec((x, y, -float(geo["base_to_motor"])))}" gravcomp="1">'
            f'<joint name="motor_{t}" class="motor"/>'
            f'<inertial pos="0 0 0" mass="{float(motor["reflected_mass"]):.9g}" diaginertia="1 1 1"/>'
            f'<geom type="sphere" size="0.004"/>'
            f'<site name="spool_site_{t}"/></body>'
        )

    chain = []
    for j in range(1, lay.n_links + 1):
        length = lay.link_lengths[j - 1]
        body = [
            f'<body name="link_{j}" pos="0 0 {0.0 if j == 1 else lay.link_lengths[j - 2]:.9g}">',
            f'<joint name="bend_x_{j}" class="backbone" axis="1 0 0"/>',
            f'<joint name="bend_y_{j}" class="backbone" axis="0 1 0"/>',
            f'<inertial pos="0 0 {length:.9g}" mass="{link_mass:.9g}" diaginertia="{_vec(disk_inertia)}"/>',
            f'<geom type="capsule" fromto="0 0 0 0 0 {length:.9g}" size="0.00125"/>',
            f'<geom type="cylinder" pos="0 0 {length:.9g}" size="{disk_r:.9g} 0.001"/>',
        ]
        body += [_site(f"disk_{j}_{t}", hole(t, length)) for t in range(9) if lay.last_link(t) >= j]
        if j == lay.n_links:
            body.append(f'<site name="tip" pos="0 0 {length:.9g}"/>')
            body.append(
                f'<body name="payload" pos="0 0 {length + float(load["offset"]):.9g}">'
                f'<inertial pos="0 0 0" mass="{max(payload_mass, 1e-9):.9g}" '
                f'diaginertia="{_vec([0.4 * max(payload_mass, 1e-9) * float(load["radius"]) ** 2] * 3)}"/>'
                f'<geom type="sphere" size="{float(load["radius"]):.9g}"/></body>'
            )
        chain.append("".join(body))
    chain.append("</body>" * lay.n_links)

    spatial = sim["tendon_model"] == "spatial"
    tendons = []
    for t in range(9):
        if spatial:
            spool = f'<site site="spool_site_{t}"/>'
            route = f'<site site="hole_{t}"/>' + "".join(
                f'<site site="disk_{j}_{t}"/>' for j in range(1, lay.last_link(t) + 1))
        else:
            # Pulling the spool in (q > 0) lengthens the cable; the sines are the moment arms.
            angle = lay.tendon_angle[t]
            arm_x, arm_y = radius * np.sin(angle), -radius * np.cos(angle)
            spool = f'<joint joint="motor_{t}" coef="1"/>'
            route = "".join(f'<joint joint="bend_x_{j}" coef="{arm_x:.9g}"/>'
                            f'<joint joint="bend_y_{j}" coef="{arm_y:.9g}"/>' for j in range(1, lay.last_link(t) + 1))
        kind = "spatial" if spatial else "fixed"
        slack = lay.cable_rest_length[t] - float(trans["pretension"]) / float(trans["stiffness"])
        # The spring pushes below the lower end of its dead band: a cable's geometric length 0.
        floor = lay.cable_rest_length[t] - lay.cable_path_length[t]
        tendons.append(
            f'<{kind} name="cable_{t}" stiffness="{float(trans["stiffness"]):.9g}" '
            f'springlength="{floor:.9g} {slack:.9g}">{spool}{route}</{kind}>'
        )
        tendons.append(
            f'<{kind} name="route_{t}" frictionloss="{float(fric["base"]):.9g}" '
            f'solreffriction="{_vec(fric["solreffriction"])}" solimpfriction="{_vec(fric["solimpfriction"])}">'
            f'{route}</{kind}>'
        )

    kp = float(motor["holding_stiffness"])
    kd = kp * float(motor["time_constant"])
    stall = float(motor["stall_force"])
    actuators = [
        f'<general name="drive_{t}" joint="motor_{t}" dyntype="integrator" gainprm="{kp:.9g}" '
        f'biastype="affine" biasprm="0 {-kp:.9g} {-kd:.9g}" '
        f'forcelimited="true" forcerange="{-stall:.9g} {stall:.9g}"/>'
        for t in range(9)
    ]

    return "\n".join([
        '<mujoco model="tdcr">',
        '<compiler angle="radian" autolimits="true"/>',
        f'<option timestep="{float(sim["timestep"]):.9g}" integrator="{sim["integrator"]}" solver="{sim["solver"]}" '
        f'gravity="{_vec(sim["gravity"])}"><flag contact="disable"/></option>',
        "<default>",
        '<geom contype="0" conaffinity="0" mass="0"/>',
        '<site size="0.002"/>',
        '<default class="backbone"><joint type="hinge" '
        f'stiffness="{float(bone["joint_stiffness"]):.9g}" damping="{float(bone["joint_damping"]):.9g}" '
        f'armature="{float(bone["armature"]):.9g}" range="{-joint_range:.9g} {joint_range:.9g}"/></default>',
        '<default class="motor"><joint type="slide" axis="0 0 -1"/></default>',
        "</default>",
        "<worldbody>",
        *world,
        *chain,
        "</worldbody>",
        "<tendon>",
        *tendons,
        "</tendon>",
        "<actuator>",
        *actuators,
        "</actuator>",
        "</mujoco>",
    ])
