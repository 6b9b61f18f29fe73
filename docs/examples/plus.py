import torch
from baornn_torch import Circle, UnrolledNetwork, build_kinematics, presets

kin = build_kinematics("urdf/iiwa14.urdf", tool_length=0.30, backend="fused")
rcm = torch.tensor([0.55, 0.0, 0.35], dtype=torch.float64)
home = torch.tensor([[0.0, 0.5, 0.0, -1.2, 0.0, 0.9, 0.0]], dtype=torch.float64).repeat(4, 1)
path = Circle(radius=0.03)
cell = presets.baornn_plus(kin, rcm, seed=0)                              # every part on, Λ = 2.5, 64 pairs
net = UnrolledNetwork(cell, iterations_per_step=10)                       # BAORNN+'s budget: K = 10 ...
out = net(home, path.reference(rcm, 1000), start_reference=path.start(rcm), lead_in=path.lead_in(rcm, 1000, 50))  # ... and a lead-in
print(f"tracking RMS {out.tracking_error.square().mean().sqrt() * 1e3:.1e} mm, d_perp max {out.d_perp.max() * 1e3:.1e} mm")
