# Fixed(0.4) on a binary θ (the paper's Ant grid, Figure 5): ψ = P(θ = rare value) = 0.4 every iteration.
defaults:
  - fixed
  - _self_
name: fixed_0.4
schedule:
  psi: [0.4]
