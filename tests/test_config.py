"""Every config group composes and builds (Hydra compose API); bad values fail with a clear error."""

import pytest
import torch
from hydra.errors import ConfigCompositionException
from omegaconf.errors import ValidationError

from baornn_torch.errors import ConfigError, ModelError
from baornn_torch.experiment import build_experiment
from baornn_torch.plus import AdaptiveStepSize, LimitAwareStep, PredictiveRobot, SelfMotionFilter, ShapedAntennae, ZoneSelfMotion
from baornn_torch.plus.model_robot import ModelRobotStep
from baornn_torch.presets import PAPER_SWITCHES, PLUS_BUDGET, PLUS_SWITCHES

from .conftest import make_config


def test_default_config_values():
    cfg = make_config()
    assert cfg.robot.name == "iiwa14" and cfg.trajectory.kind == "circle" and cfg.controller.name == "baornn"
    assert list(cfg.scene.rcm_point) == [0.55, 0.0, 0.35] and cfg.scene.tip_length == 0.30
    # the default experiment is the paper's Figure 8 (circle, Λ = 2.5, here at K = 30); Λ = 0 is one override away
    assert cfg.scene.incision_radius == 0.005 and cfg.controller.rcm_weight == 2.5 and cfg.controller.iterations_per_step == 30
    assert make_config(["experiment=paper_circle_lambda0"]).controller.rcm_weight == 0.0


@pytest.mark.parametrize(
    "overrides",
    [
        [],
        ["trajectory=line"],
        ["robot=ur5e", "scene.rcm_point=[0.45,0.1,0.3]", "scene.tip_length=0.2"],
        ["controller.rcm_weight=2.5", "controller.iterations_per_step=3", "dtype=float32"],
        ["kinematics.backend=fused", "trials=3", "seed=4", "scene.incision_radius=0.004"],
        ["experiment=paper_circle_lambda0"],
        ["experiment=paper_circle_lambda2.5"],
        ["experiment=paper_line_lambda0"],
        ["experiment=paper_line_lambda3"],
    ],
)
def test_groups_compose_and_build(overrides):
    cfg = make_config(overrides)
    kin, net, home, reference, start, rcm, _, _ = build_experiment(cfg)
    assert home.shape == (cfg.trials, kin.n_joints)
    assert reference.shape == (cfg.steps, cfg.trials, 3)
    assert reference.dtype == (torch.float32 if cfg.dtype == "float32" else torch.float64)
    torch.testing.assert_close(rcm, torch.tensor(list(cfg.scene.rcm_point), dtype=rcm.dtype))


def test_presets_set_the_paper_values():
    assert make_config(["experiment=paper_circle_lambda2.5"]).controller.rcm_weight == 2.5
    cfg = make_config(["experiment=paper_line_lambda3"])
    assert cfg.controller.rcm_weight == 3.0 and cfg.trajectory.kind == "line"


@pytest.mark.parametrize("name, switches", [("baornn", PAPER_SWITCHES), ("baornn_plus", PLUS_SWITCHES)])
def test_controller_configs_hold_their_presets_switches(name, switches):
    cfg = make_config([f"controller={name}"])
    assert {key: cfg.controller[key] for key in switches} == switches  # the YAML spells the preset's switches
    if name == "baornn_plus":
        assert {key: cfg.controller[key] for key in PLUS_BUDGET} == PLUS_BUDGET and cfg.controller.rcm_weight == 2.5


def test_baornn_plus_preset_turns_every_part_on():
    cfg = make_config(["controller=baornn_plus"])
    kin, net, home, reference, start, rcm, lead_in, _ = build_experiment(cfg)
    cell = net.cell
    assert cell.pairs == 64 and isinstance(cell.step_size, AdaptiveStepSize) and isinstance(cell.selector, LimitAwareStep)
    assert [type(p) for p in cell.per_step.parts] == [ShapedAntennae, SelfMotionFilter, ZoneSelfMotion, PredictiveRobot, ModelRobotStep]
    assert net.iterations_per_step == 10 and lead_in.shape == (50, cfg.trials, 3)
    # the ramp lead-in ends one slow step (u_L < 1 path step) before x_r(0) and starts from rest
    first_step = torch.linalg.vector_norm(reference[1, 0] - reference[0, 0])
    into_start = torch.linalg.vector_norm(start - lead_in[-1, 0])
    assert 0.9 * first_step < into_start < first_step
    assert torch.linalg.vector_norm(lead_in[1, 0] - lead_in[0, 0]) < 0.01 * first_step


def test_unknown_key_and_wrong_type_are_refused_by_the_schema():
    with pytest.raises(ConfigCompositionException, match="controller.nonsense"):
        make_config(["controller.nonsense=1"])
    with pytest.raises(ConfigCompositionException, match="nonsense"):
        make_config(["nonsense=1"])
    with pytest.raises((ConfigCompositionException, ValidationError), match="steps"):
        make_config(["steps=many"])


@pytest.mark.parametrize(
    "overrides, error, message",
    [
        (["controller.rcm_weight=-1"], ConfigError, r"rcm_weight \(Λ\) must be finite and >= 0, got -1"),
        (["scene.tip_length=0"], ConfigError, "scene.tip_length must be a finite length > 0 m, got 0"),
        (["scene.incision_radius=-0.001"], ConfigError, "scene.incision_radius must be a finite radius > 0 m"),
        (["scene.rcm_point=[0.5,nan,0.3]"], ConfigError, "scene.rcm_point must be 3 finite numbers"),
        (["dtype=float16"], ConfigError, "dtype must be one of"),
        (["trajectory.kind=figure8"], ConfigError, "trajectory must be one of"),
        (["controller.name=magic"], ConfigError, "controller.name must be one of"),
        (["robot.urdf=urdf/missing.urdf"], ModelError, "URDF file not found"),
        (["robot.end_link=nowhere"], ModelError, "valid links"),
        (["scene.home=[0,0,0]"], ConfigError, "home pose has 3 joints, iiwa14 has 7"),
        (["scene.home=[0,3,0,0,0,0,0]"], ConfigError, "outside the joint limits"),
        (["trials=0"], ConfigError, "trials must be >= 1"),
        (
            ["controller=baornn_plus", "controller.lead_in_profile=jerk"],
            ConfigError,
            r"controller.lead_in_profile must be one of \['ramp', 'constant'\], got 'jerk'",
        ),
        (["controller=baornn_plus", "controller.predictive=false"], ConfigError, "self_motion_filter=True needs predictive=True"),
    ],
)
def test_bad_values_fail_with_one_clear_message(overrides, error, message):
    with pytest.raises(error, match=message):
        build_experiment(make_config(overrides))
