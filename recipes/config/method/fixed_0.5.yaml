# Fixed(0.5) on a binary θ (the paper's Ant grid, Figure 5): ψ = P(θ = rare value) = 0.5 every iteration.
defaults:
  - fixed
  - _self_
name: fixed_0.5
schedule:
  psi: [0.5]
