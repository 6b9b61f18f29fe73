"""Build a controller cell from its config: the ``controller=`` choices of the Hydra app."""

from __future__ import annotations

from . import presets
from .baselines import ExtendedJacobianRCM, JacobianPseudoInverse
from .errors import ConfigError, require
from .kinematics import Kinematics

BAORNN_FAMILY = ("baornn", "baornn_plus")


def build_controller(cfg, kinematics: Kinematics, rcm_point, seed: int, keep_out=None, incision_radius: float = 0.005):
    """A cell for ``cfg.name``: ``baornn`` (the paper), ``baornn_plus``, ``jmpi``, ``rcm_jacobian`` or ``qp_vfi``;
    ``keep_out`` zones go to the BAORNN family and the QP peer, the ones that honour them; the QP peer
    bounds d⊥ by ``incision_radius`` at most."""
    name = cfg.name
    require(
        name in CONTROLLERS,
        ConfigError,
        f"controller.name must be one of {sorted(CONTROLLERS)}, got {name!r}",
    )
    # keep-out zones enter the BAORNN family's g and the QP's inequalities; a Jacobian controller cannot see
    # them (the run measures its clearance all the same, so a table can say that it enters them)
    if name in BAORNN_FAMILY:
        return _baornn(cfg, kinematics, rcm_point, seed, keep_out)
    if name == "qp_vfi":
        return _qp_vfi(cfg, kinematics, rcm_point, keep_out, incision_radius)
    return CONTROLLERS[name](cfg, kinematics, rcm_point, seed)


def _baornn(cfg, kinematics, rcm_point, seed, keep_out=None):
    """Both names build through :func:`~baornn_torch.presets.compose`: their YAML files hold the preset's
    switches, and any switch can be overridden on the command line."""
    return presets.compose(
        kinematics,
        rcm_point,
        cfg.rcm_weight,
        pairs=cfg.pairs,
        adaptive_step=cfg.adaptive_step,
        shaped_antennae=cfg.shaped_antennae,
        predictive=cfg.predictive,
        self_motion_filter=cfg.self_motion_filter,
        zone_self_motion=cfg.zone_self_motion,
        model_robot=cfg.model_robot,
        limit_avoidance=cfg.limit_avoidance,
        limit_band=cfg.limit_band,
        antenna_gain=cfg.antenna_gain,
        step_gain=cfg.step_gain,
        step_expand=cfg.step_expand,
        step_shrink=cfg.step_shrink,
        scale_min=cfg.scale_min,
        scale_max=cfg.scale_max,
        insertion_weight=cfg.insertion_weight,
        keep_out=keep_out,
        seed=seed,
        rng=cfg.rng,
    )


def _jmpi(cfg, kinematics, rcm_point, seed):
    return JacobianPseudoInverse(kinematics, rcm_point, rcm_weight=cfg.rcm_weight, gain=cfg.gain, damping=cfg.damping)


def _rcm_jacobian(cfg, kinematics, rcm_point, seed):
    return ExtendedJacobianRCM(kinematics, rcm_point, rcm_weight=cfg.rcm_weight, gain=cfg.gain, damping=cfg.damping)


def _qp_vfi(cfg, kinematics, rcm_point, keep_out, incision_radius):
    from .qp import QPVFIController  # the QP solvers are an optional extra

    bound = cfg.incision_bound if cfg.incision_bound is not None else 0.2 * incision_radius
    return QPVFIController(
        kinematics,
        rcm_point,
        rcm_weight=cfg.rcm_weight,
        gain=cfg.gain,
        damping=cfg.damping,
        rcm_task_weight=cfg.rcm_task_weight,
        incision_bound=bound,
        incision_radius=incision_radius,
        incision_gain=cfg.incision_gain,
        zone_gain=cfg.zone_gain,
        joint_gain=cfg.joint_gain,
        keep_out=keep_out,
        solver=cfg.solver,
        tolerance=cfg.solver_tolerance,
    )


CONTROLLERS = {"baornn": _baornn, "baornn_plus": _baornn, "jmpi": _jmpi, "rcm_jacobian": _rcm_jacobian, "qp_vfi": _qp_vfi}
