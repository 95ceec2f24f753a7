"""The neural controller node on a real graph: simulated driver, mocap bridge, reference node.

With a tiny exported model it answers every motor_state tick with a motor_command stamped with
that tick once enabled (zero before), and a stale tip_pose gives zero velocity and a HOLD status.
"""

import time

import numpy as np
import pytest

from tdcr_core.resources import config_path
from tdcr_core.topics import NAMESPACE
from tdcr_testing.graph_helpers import Observer
from tdcr_testing.tiny_model import WATCH_OFF, tiny_model_dir

pytestmark = [pytest.mark.ros, pytest.mark.timeout(180)]


def test_neural_controller_answers_every_tick_and_holds_on_stale_tip_pose(ros_context, launch_node,
                                                                          tmp_path_factory):
    model_dir = tiny_model_dir(tmp_path_factory)
    nodes = [
        launch_node("tdcr_driver.driver_node", namespace=NAMESPACE, name="driver",
                    params_file=config_path("tdcr_driver", "driver.yaml"), params={"autostart": True}),
        launch_node("tdcr_mocap_bridge.bridge_node", namespace=NAMESPACE, name="mocap_bridge",
                    params_file=config_path("tdcr_mocap_bridge", "mocap_bridge.yaml")),
        launch_node("tdcr_controller.reference_node", namespace=NAMESPACE, name="reference",
                    params_file=config_path("tdcr_controller", "reference.yaml"), params={"trajectory": "O"}),
        launch_node("tdcr_controller.neural_node", namespace=NAMESPACE, name="neural_controller",
                    params_file=config_path("tdcr_controller", "neural_controller.yaml"),
                    params={"model_dir": str(model_dir), **WATCH_OFF}),
    ]
    driver, bridge, _, controller = nodes
    observer = Observer(ros_context, "neural_graph_observer")

    # before enable: zero velocity answering the ticks, IDLE
    observer.wait_for(lambda: len(observer.commands) >= 20 and observer.statuses, 90.0, "idle commands", nodes)
    assert all(not np.any(u) for _, _, u in observer.commands)
    assert observer.statuses[-1][1].state == observer.statuses[-1][1].STATE_IDLE

    response = observer.enable("neural_controller", nodes)
    assert response.success, response.message
    observer.wait_for(lambda: any(np.any(u) for _, _, u in observer.commands), 30.0, "a non-zero command", nodes)
    # one command per tick, stamped with the tick, over the next 50 ticks (counted, not timed: a
    # loaded machine delivers them later, not fewer)
    since = time.monotonic()
    first_tick = len(observer.ticks)
    observer.wait_for(lambda: len(observer.ticks) >= first_tick + 53, 30.0, "53 more ticks", nodes)
    ticks = observer.ticks[first_tick:-3]
    answered = {stamp for _, stamp, _ in observer.commands}
    missing = [t for t in ticks if t not in answered]
    assert not missing, f"{len(missing)} of {len(ticks)} ticks got no motor_command"
    assert all(abs(u.reshape(3, 3).sum(axis=1)).max() < 1e-12 for _, _, u in observer.commands)
    assert all(np.abs(u).max() <= 4e-3 * np.pi + 1e-12 for _, _, u in observer.commands)
    running = [m for t, m in observer.statuses if t > since]
    assert running and all(m.controller == "neural" for m in running)
    assert any(m.state == m.STATE_RUNNING and m.active for m in running)

    # the tip pose goes stale: zero velocity every tick and a HOLD naming tip_pose
    bridge.stop()
    cut = time.monotonic()

    def holding():
        # Status and command of a tick come on two topics, in either order: wait for both.
        recent = [m for t, m in observer.statuses if t > cut + 0.2]
        late = [u for t, _, u in observer.commands if t > cut + 0.2]
        return len(recent) >= 10 and len(late) >= 10 and all(m.state == m.STATE_HOLD for m in recent[-10:])

    observer.wait_for(holding, 10.0, "HOLD after the bridge stopped", nodes)
    recent_status = [m for t, m in observer.statuses if t > cut + 0.2][-1]
    assert "tip_pose stale" in recent_status.reason and not recent_status.active
    late = [u for t, _, u in observer.commands if t > cut + 0.2]
    assert len(late) >= 10 and all(not np.any(u) for u in late)
    assert driver.alive() and controller.alive()
    observer.node.destroy_node()
