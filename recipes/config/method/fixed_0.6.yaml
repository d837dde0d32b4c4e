# Fixed(0.6) on a binary θ (the paper's Ant grid, Figure 5): ψ = P(θ = rare value) = 0.6 every iteration.
defaults:
  - fixed
  - _self_
name: fixed_0.6
schedule:
  psi: [0.6]
