# Fixed(0.7) on a binary θ (the paper's Ant grid, Figure 5): ψ = P(θ = rare value) = 0.7 every iteration.
defaults:
  - fixed
  - _self_
name: fixed_0.7
schedule:
  psi: [0.7]
