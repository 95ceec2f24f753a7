"""Parameter schema of the mocap bridge node (tdcr_core.parameters), defaults from
ResamplerConfig; config/mocap_bridge.yaml holds the same values (a test checks them against it).
ResamplerConfig checks the transforms (unit quaternions) and the relations between the values."""

from tdcr_core.parameters import Param
from tdcr_mocap_bridge.adapters import ADAPTERS
from tdcr_mocap_bridge.resampler import ResamplerConfig

_DEFAULTS = ResamplerConfig().parameters()  # the resampler's defaults, by parameter name
_POSITIVE = dict(low=0.0, high=10.0, low_open=True)
_NON_NEGATIVE = dict(low=0.0, high=10.0)

BRIDGE = {
    "input_adapter": Param("pose_stamped", "which mocap driver message arrives on mocap/pose",
                           choices=tuple(ADAPTERS)),
    "rigid_body_name": Param("", "rigid_bodies adapter: the body used"),
    "mocap_to_base.translation": Param(_DEFAULTS["mocap_to_base.translation"],
                                       "[m] pose of the mocap world in tdcr_base", low=-100.0, high=100.0, length=3),
    "mocap_to_base.rotation": Param(_DEFAULTS["mocap_to_base.rotation"], "quaternion [x, y, z, w] of that pose",
                                    low=-1.0, high=1.0, length=4),
    "body_to_tip.translation": Param(_DEFAULTS["body_to_tip.translation"], "[m] tip frame in the rigid body's frame",
                                     low=-10.0, high=10.0, length=3),
    "body_to_tip.rotation": Param(_DEFAULTS["body_to_tip.rotation"], "quaternion [x, y, z, w] of the tip frame",
                                  low=-1.0, high=1.0, length=4),
    "mocap_latency": Param(_DEFAULTS["mocap_latency"], "[s] subtracted from every sample stamp", low=0.0, high=1.0),
    "max_gap": Param(_DEFAULTS["max_gap"], "[s] longest gap a tick may be interpolated across", low=0.0, high=1.0,
                     low_open=True),
    "decision_timeout": Param(_DEFAULTS["decision_timeout"], "[s] after a tick, stop waiting for a later sample",
                              low=0.0, high=1.0, low_open=True),
    "max_speed": Param(_DEFAULTS["max_speed"], "[m/s] faster apparent tip motion is a jump", **_POSITIVE),
    "max_angular_speed": Param(_DEFAULTS["max_angular_speed"], "[rad/s] faster apparent rotation is a jump",
                               low=0.0, high=100.0, low_open=True),
    "jump_position_tolerance": Param(_DEFAULTS["jump_position_tolerance"], "[m] added to max_speed * dt",
                                     **_NON_NEGATIVE),
    "jump_angle_tolerance": Param(_DEFAULTS["jump_angle_tolerance"], "[rad] added to max_angular_speed * dt",
                                  **_NON_NEGATIVE),
    "reacquire_samples": Param(_DEFAULTS["reacquire_samples"],
                               "consistent jump-rejected samples that replace the track", low=1, high=1000),
    "buffer_duration": Param(_DEFAULTS["buffer_duration"], "[s] history of accepted samples kept", **_POSITIVE),
    "diagnostics_period": Param(1.0, "[s] /diagnostics period (also on every state change)", **_POSITIVE),
}
