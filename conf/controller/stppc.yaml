# The paper's controller with the Section 4 gains. Readings of garbled equations are chosen
# by the string options (reports/reconstruction.md lists the alternatives).
name: stppc
c: [52.0, 58.0]
gamma: [13.0, 17.0]
sigma: [13.0, 24.0]
k_d: [30.0, 50.0]
b_l: [0.5, 0.5]
b_u: [0.5, 0.5]
r: [1.0, 1.0]          # r_j: not given (assumption A7)
theta0: [0.0, 0.0]     # theta_hat(0): not given (assumption A8)
tau: 0.002
beta: 1.0              # text: beta_i = 1; list: beta = 0.5 (R6)
F_0: 5.0
F_inf: 0.05
T_a: 0.56
T_b: 3.0
a_F: 5.0               # listed, unused by the default F_form (R3)
T_t: 5.0               # listed, matches no equation (recorded only)
F_form: paper          # paper | normalized | exponential (R3)
observer: true
aux: true
shift: true
aux_top: algebraic     # algebraic | integrated (R5)
observer_base: state   # state | barrier (R8)
theta_placement: divided   # divided | multiplied (R9)
adaptive_form: sigma_outside  # sigma_outside | sigma_inside (R10)
# baseline-only fields (unused by stppc)
T_p: 3.0
g_pt: 0.5
kappa: 2.0
fault_rho: 1.0
fault_bias: 0.0
