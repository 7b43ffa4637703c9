# Stand-in for the comparison method of ref. [30] (adaptive backstepping fault-tolerant
# control with practical prescribed-time stability): fixed bounds (no auxiliary system), no
# observer, no shift, prescribed-time bound with settling time T_p, predefined-time terms.
defaults:
  - stppc
  - _self_
name: ptftc
observer: false
aux: false
shift: false
T_p: 3.0      # settling time of the prescribed-time bound (= the paper's T_b)
g_pt: 0.5     # exponent g of sig^(1-g) + sig^(1+g), 0 < g < 1
kappa: 2.0    # F_p = (F_0 - F_inf)(1 - t/T_p)^kappa + F_inf
fault_rho: 1.0   # actuator effectiveness (1: healthy)
fault_bias: 0.0  # additive actuator fault u_bar
