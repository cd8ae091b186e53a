"""cellmig-lab: physics added to cellmig from outside, through entry points only.

- `maxwell_neo_hookean` (material): a neo-Hookean spring in parallel with a Maxwell branch
  (spring μ_v in series with a dashpot of time τ), for cell-junction remodelling;
- `active_tension` (material): neo-Hookean plus an in-plane active tension T_a, written as
  its energy Ψ alone (cellmig.materials.energy derives P and the tangent);
- `relaxation` (flow rule): ṗ = κ∇²p − p/τ (+ γ∇E_s), boundary layers of length √(κτ);
- `saturating` (traction law): f̃ = f_max E_s/(E_s + E_half).
"""
__version__ = "0.1.0"
