# Fixed(0.3) on a binary θ (the paper's Ant grid, Figure 5): ψ = P(θ = rare value) = 0.3 every iteration.
defaults:
  - fixed
  - _self_
name: fixed_0.3
schedule:
  psi: [0.3]
