# Benchmark design (not the paper's): STPPC's backstepping, DSC filters, observer and adaptive
# laws with FIXED bounds (no auxiliary system of eq. 9) and the anti-windup auxiliary system of
# Chen, Ge and Ren (Automatica 2011) in the last coordinate, Q_n = x_n - w_{n,f} - lambda
# (stppc.designs.awbs). Parameters and their choice: reports/reconstruction.md, "Benchmark design awbs".
defaults:
  - stppc
  - _self_
name: awbs
aux: false                 # fixed bounds P_l = P_u = F
c_lambda: 1.0              # > 1/2 (Chen-Ge-Ren); slow forgetting, like the b = 0.5 1/s of eq. (9)
mu: 0.01                   # = F_inf / 5
lambda_form: published     # published (lambda' = 0 in |lambda| < mu) | linear (-c lambda + Delta u)
