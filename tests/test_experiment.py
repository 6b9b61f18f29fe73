"""What a run builds, one step at a time (experiment.py): each step alone from a composed config, against
values worked out from the config by hand, and the steps together as build_experiment builds them."""

import math

import pytest
import torch

from baornn_torch.errors import ConfigError
from baornn_torch.experiment import (
    build_controller_parts,
    build_experiment,
    build_lead_in,
    build_loop,
    build_path,
    build_plant,
    build_robot,
    build_scene,
    run_length,
)
from baornn_torch.plant.servo_law import ServoLaw
from baornn_torch.recorded import Recorded

from .conftest import RCM_POINT, make_config


def test_the_robot_is_the_configured_arm_at_its_home_pose():
    cfg = make_config(["robot=ur5e", "scene.tip_length=0.2"])
    robot = build_robot(cfg)
    assert robot.kinematics.n_joints == 6 and robot.kinematics.tool_length == pytest.approx(0.2)
    assert robot.home.tolist() == list(cfg.robot.home)
    with pytest.raises(ConfigError, match=r"home pose has 3 joints, iiwa14 has 7"):
        build_robot(make_config(["scene.home=[0,0,0]"]))


def test_the_scene_holds_the_port_and_its_zones_avoided_or_only_measured():
    cfg = make_config(["scene=anatomy"])
    robot = build_robot(cfg)
    scene = build_scene(cfg, robot.kinematics)
    assert scene.rcm_point.tolist() == list(cfg.scene.rcm_point) and scene.incision_radius == cfg.scene.incision_radius
    assert scene.keep_out is not None and scene.avoided is scene.keep_out and not scene.motion.moves
    measured = build_scene(make_config(["scene=anatomy", "scene.keep_out_mode=measure"]), robot.kinematics)
    assert measured.keep_out is not None and measured.avoided is None
    with pytest.raises(ConfigError, match="moves the port in seconds: set dt"):
        build_scene(make_config(["scene.port_motion.kind=breathing"]), robot.kinematics)


def test_the_path_is_the_circle_the_config_describes_at_every_step_and_trial():
    cfg = make_config(["steps=40", "trials=3"])
    robot = build_robot(cfg)
    path = build_path(cfg, build_scene(cfg, robot.kinematics))
    assert path.reference.shape == (40, 3, 3)
    # eq. 27 by hand: the centre 0.10 m below P_rcm, every point 0.03 m from it in the x-y plane
    centre = torch.tensor(RCM_POINT, dtype=torch.float64) + torch.tensor([0.0, 0.0, -0.10], dtype=torch.float64)
    offsets = path.reference - centre
    torch.testing.assert_close(offsets[..., :2].norm(dim=-1), torch.full((40, 3), 0.03, dtype=torch.float64))
    assert offsets[..., 2].abs().max() < 1e-15
    assert torch.equal(path.reference[:, 0], path.reference[:, 2])  # every trial the same path
    torch.testing.assert_close(path.start, path.reference[0, 0], atol=0.03 * 2 * math.pi / 40 * 1.01, rtol=0)


def test_a_recording_sets_the_run_length_when_steps_is_null():
    cfg = make_config(["experiment=recorded_path", "steps=null"])
    recorded = run_length(cfg)
    assert isinstance(recorded, Recorded)
    assert cfg.steps == max(1, round(recorded.recording.duration / cfg.dt)) and recorded.span == pytest.approx(cfg.steps * cfg.dt)
    assert run_length(make_config(["steps=5"])) is None
    with pytest.raises(ConfigError, match="steps=null takes the run's length from a recording"):
        run_length(make_config(["steps=null"]))


def test_the_controller_step_builds_the_configured_cell_and_its_settling():
    cfg = make_config(["controller=baornn_plus", "controller.rcm_weight_schedule=adaptive", "trials=2"])
    robot = build_robot(cfg)
    parts = build_controller_parts(cfg, robot.kinematics, build_scene(cfg, robot.kinematics))
    assert parts.cell.pairs == cfg.controller.pairs and parts.settle_cell is not parts.cell
    assert parts.settle_options.max_iterations == cfg.settle.max_iterations
    assert parts.rcm_schedule is not None and parts.cell.rcm_weight.shape == (2,)
    assert build_controller_parts(make_config(), robot.kinematics, build_scene(make_config(), robot.kinematics)).rcm_schedule is None


def test_settled_starts_are_stored_where_settle_cache_says_or_else_where_the_environment_does(tmp_path, monkeypatch):
    def folder(*overrides):
        cfg = make_config(overrides)
        robot = build_robot(cfg)
        return build_controller_parts(cfg, robot.kinematics, build_scene(cfg, robot.kinematics)).settle_options.cache

    # an unset settle.cache leaves it to the settling, which reads $BAORNN_SETTLE_CACHE (tests/test_rollout.py)
    monkeypatch.setenv("BAORNN_SETTLE_CACHE", str(tmp_path / "from-env"))
    assert folder(f"settle.cache={tmp_path / 'set'}") == str(tmp_path / "set") and folder() is None


def test_the_plant_step_closes_the_loop_as_plant_feedback_says():
    kinematic = make_config()
    robot = build_robot(kinematic)
    scene = build_scene(kinematic, robot.kinematics)
    assert build_plant(kinematic, robot, scene) == (None, None, None, None, None)
    cfg = make_config(["plant=mujoco", "dt=0.01"])
    inverted = build_plant(cfg, robot, scene)
    assert inverted.plant is inverted.model and isinstance(inverted.servo_law, ServoLaw)
    assert inverted.monitor is not None and inverted.compensation is not None
    compensated = build_plant(make_config(["plant=mujoco", "dt=0.01", "plant.feedback=compensate"]), robot, scene)
    assert compensated.servo_law is None and compensated.compensation is not None
    with pytest.raises(ConfigError, match="plant.feedback must be one of"):
        build_plant(make_config(["plant=mujoco", "dt=0.01", "plant.feedback=guess"]), robot, scene)


def test_an_arm_on_a_bus_is_the_loops_plant_and_the_configured_one_its_model():
    class Link:  # the part of RemoteArm the plant step reads
        compensation_defaults = (0.015, 0.2)

    cfg = make_config(["plant=mujoco", "dt=0.01"])
    robot = build_robot(cfg)
    scene = build_scene(cfg, robot.kinematics)
    link = Link()
    parts = build_plant(cfg, robot, scene, link=link)
    assert parts.plant is link and parts.model is not None and parts.monitor is None and parts.servo_law is not None
    controller = build_controller_parts(cfg, robot.kinematics, scene)
    network = build_loop(cfg, controller, parts._replace(plant=None), scene)  # a loop around no plant, as it is built
    assert network.closed_loop is None and network.safety.incision_radius == scene.incision_radius


def test_a_physics_plant_lengthens_the_lead_in_to_plant_lead_in_s():
    cfg = make_config(["plant=mujoco", "dt=0.01", "controller.lead_in_steps=3", "steps=20"])
    robot = build_robot(cfg)
    scene = build_scene(cfg, robot.kinematics)
    path = build_path(cfg, scene)
    lead_in, port, reference = build_lead_in(cfg, path, scene, build_plant(cfg, robot, scene))
    assert lead_in.shape == (round(cfg.plant.lead_in_s / cfg.dt), 1, 3) and port is None and reference is path.reference
    none, _, _ = build_lead_in(make_config(["steps=20"]), path, scene, build_plant(make_config(), robot, scene))
    assert none is None


def test_the_steps_together_are_build_experiment():
    cfg = make_config(["experiment=clinical_breathing", "plant=mujoco", "steps=30", "trials=2"])
    experiment = build_experiment(cfg)
    robot = build_robot(cfg)
    scene = build_scene(cfg, robot.kinematics)
    path = build_path(cfg, scene)
    lead_in, port, reference = build_lead_in(cfg, path, scene, build_plant(cfg, robot, scene))
    assert torch.equal(experiment.reference, reference) and torch.equal(experiment.lead_in, lead_in)
    assert torch.equal(experiment.port.steps, port.steps) and torch.equal(experiment.home, robot.home.expand(2, -1))
    assert experiment.network.plant is not None and experiment.network.closed_loop.commands.law is not None
