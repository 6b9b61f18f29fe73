import torch
from hydra import compose, initialize_config_dir
from baornn_torch.config import register_configs
from baornn_torch.kinematics import PROJECT_ROOT
from baornn_torch.planning.port_gradient import port_problem, to_disc

register_configs()
with initialize_config_dir(version_base="1.3", config_dir=str(PROJECT_ROOT / "conf")):
    cfg = compose("plan", ["plan=port_gradient", "plan.gradient.experiment=['controller=rcm_jacobian','steps=40']"])
problem = port_problem(cfg)  # the path's joint cost through a port on the 5 cm disc, one rollout a port
free = torch.zeros(1, 2, dtype=torch.float64, requires_grad=True)  # the disc's centre to start
optimiser = torch.optim.Adam([free], lr=0.5)
for step in range(8):
    optimiser.zero_grad()
    cost = problem.evaluate(problem.ports(to_disc(free, problem.radius))).cost  # a rollout, implicit backward
    cost.sum().backward()
    optimiser.step()
    print(f"step {step}: cost {float(cost):.4f}")
