# Benchmark design (not the paper's): the low-complexity prescribed performance controller of
# Bechlioulis and Rovithakis (Automatica 2014; multi-agent form IEEE TAC 2017), stppc.designs.lcppc.
# No approximator, no observer, no filter, no adaptive law, no shift function: exponential
# bounds rho_j(t) = (rho_j,0 - rho_j,inf) exp(-l t) + rho_j,inf, alpha_j = -k_j ln((1+xi_j)/(1-xi_j)).
# Parameters and their tuning rule: reports/reconstruction.md, "Benchmark design lcppc".
defaults:
  - stppc
  - _self_
name: lcppc
observer: false
aux: false
shift: false
F_0: 5.0            # rho_1,0: as STPPC
F_inf: 0.05         # rho_1,inf: as STPPC
k: [1.3375, 29.25]  # k_j = (c_j + 3/2) rho_j,inf / 2, k_n = (c_n + 1/2) rho_n,inf / 2
rho_0: [100.0]      # rho_j,0, levels j = 2..n
rho_inf: [1.0]      # rho_j,inf, levels j = 2..n
rho_decay: 1.5317   # l = ln((F_0 - F_inf)/F_inf)/T_b: rho_1(T_b) = 2 F_inf
