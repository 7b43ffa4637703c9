# @package robustness
# The robustness stage's design points (the `robustness` node): its Sobol design over the unknowns
# and the sweep settings. Shared by conf/robustness.yaml and conf/tradeoff.yaml, so that the
# tradeoff stage runs at the same points (same parameters, samples and seed).
samples: 512          # Sobol points (a power of two); 64 for make reproduce
seed: 20250816        # seed of the scrambled Sobol design (and of the calibration)
chunk: 32             # design points per kernel call (x3 runs: STPPC, baseline, baseline unsaturated)
# Output sampling of the sweep runs (the RK4 step stays solver.dt). The stage re-evaluates the
# default point and the first `check_samples` design points at every `check_sample_dts` and
# records in run.json whether each claim verdict is the same.
sample_dt: 0.01
# Claim 4 asks whether the baseline meets the barrier inside a saturation episode; on the
# 0.01 s grid an episode that begins in the last interval before the stop has no sample. Where
# that alone fails the test, the baseline is re-run with output every refine_dt (null: never).
refine_dt: 0.001
check_sample_dts: [0.001, 0.01]
check_samples: 32
confidence: 0.95
ci_method: wilson     # wilson | exact (Clopper-Pearson), scipy.stats.binomtest
# Sensitivity (stppc.analysis.robustness.sensitivity): first-order index of each claim's
# outcome by RBD-FAST (SALib) for a continuous parameter, by the between-level correlation
# ratio for a choice; a parameter decides a claim when its index ranks first, the lower end
# of its interval (confidence, bootstrap) is at least min_index, and so is the binned
# cross-check (RBD-FAST on a Sobol design can credit an irrelevant parameter).
bins: 8               # quantile bins of the binned cross-check index, the pair index and the worst/best bin
min_index: 0.05       # the lower end of the interval (and the binned cross-check) must reach this to "decide"
resamples: 200        # bootstrap resamples of each index's interval
harmonics: 10         # RBD-FAST harmonics M (at most samples // 16, see sensitivity)
# J = m l^2 for every sampled pendulum (assumption A2: point mass)
point_mass_inertia: true
calibration:
  top: 16             # best design points that seed the search (the population size)
  maxiter: 20         # generations of scipy.optimize.differential_evolution (vectorised)
  # objective of a "good fit": at most 1, e.g. both starts within 0.7 s (claim 3 reads
  # "about 7 s" to 1 s) and converged by T_b; the table gives each unknown's range over every
  # evaluated point (Sobol or search) that fits this well
  good_fit: 1.0
  # objective = sum over 7 s, 12 s of (start error / time_scale_s)^2 + (entry delay /
  # entry_scale_s)^2 + max(0, max|zeta(T_b)| / F_inf - 1)^2 (+ failure_penalty if not ok):
  # a visible saturation episode starting 1 s off costs as much as entering the bounds T_a
  # late, or |zeta(T_b)| = 2 F_inf
  time_scale_s: 1.0
  entry_scale_s: 0.56
  failure_penalty: 100.0

# One entry per sampled unknown: register id, config key, distribution, range, reason.
# kind: uniform | loguniform | choice. `scale: torque_demand` multiplies the sampled value by
# the peak torque the leader demands of the sampled pendulum (J y0'' + m g l sin y0 + tau_f y0',
# no disturbance). Keys under controller.* are set on both controllers (the stand-in shares
# STPPC's structure and gains); baseline.* only on the baseline.
# parameters: conf/unknowns/robustness.yaml, selected beside this file by the defaults lists
# of conf/robustness.yaml and conf/tradeoff.yaml (and by conf/frontier.yaml as its unknowns).

# Register entries (and other choices) that are not sampled, and why.
not_sampled:
  A1_gravity: "g = 9.81 m/s^2 is a physical constant, not an unknown."
  A2: "J is derived, J = m l^2 (point mass), from the sampled m and l (point_mass_inertia)."
  A4_phase: "Disturbance phases stay 0: with the frequencies sampled a phase only shifts which peak of the leader's demand a disturbance peak meets."
  A9: "Initial controller states follow from the equations (w_f(0) = alpha(0), D_hat(0) = 0, L = U = 0 by eq. 9); no freedom to sample."
  A10: "The 20 s horizon is the observation window the claims are judged on, not a property of the system."
  A11: "dt is numerical; its effect is measured by the step-size checks (A11) and by the sample_dt check of this stage."
  A12: "No update law for W_hat is given; W_hat = 0 is structural (R7), not a value."
  A13: "a_F and T_t enter no equation of the default reading."
  readings: "R1-R14 are readings of garbled equations, discrete alternatives of the model rather than values; the compare stage runs each alternative (stppc.comparison.VARIANTS)."
  stated: "Values stated in Section 4 (gains, x(0), F_0, F_inf, T_a, T_b, tau, leader) are not unknowns."
  fault: "The stand-in's actuator fault (rho, u_bar) stays healthy: the paper's comparison is about saturation, not faults."
