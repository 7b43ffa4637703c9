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
parameters:
  mass:
    register: A1
    key: plant.mass
    kind: uniform
    low: 0.5
    high: 2.0
    reason: >-
      Benchmark pendulum followers of MAS papers use m of the order of 1 kg; a factor of 2
      either side of the A1 value.
  length:
    register: A1
    key: plant.length
    kind: uniform
    low: 0.5
    high: 1.5
    reason: >-
      Pendulum lengths of 0.5-1.5 m are typical of the benchmark; with J = m l^2 (A2) the
      input gain 1/J then spans 0.22-8.
  friction:
    register: A3
    key: plant.friction
    kind: loguniform
    low: 0.5
    high: 30.0
    reason: >-
      From a lightly damped, gravity-dominated pendulum (0.5 N m s/rad, common in the
      literature) to the friction-dominated A3 value (25) and a little beyond; log-uniform
      because the plausible values span two decades.
  d1_amplitude:
    register: A4
    key: disturbance.components.0.amplitude
    kind: uniform
    low: 0.0
    high: 0.3
    reason: >-
      Matched-order disturbances in this literature are small sinusoids (0.1-0.5); 0 to 3x
      the A4 value keeps d_1 small against the leader's velocity (0.75 rad/s peak).
  d1_omega:
    register: A4
    key: disturbance.components.0.omega
    kind: uniform
    low: 0.5
    high: 3.0
    reason: >-
      Frequencies of the order of the leader's (0.5 rad/s) up to a few rad/s; bounded
      derivative as Assumption 2 requires.
  d2_amplitude:
    register: A4
    key: disturbance.components.1.amplitude
    kind: uniform
    low: 0.0
    high: 2.0
    reason: >-
      Input-channel disturbance of 0 to 4x the A4 value (0.5 rad/s^2), at most about 10 %
      of the torque demand of the default pendulum.
  d2_omega:
    register: A4
    key: disturbance.components.1.omega
    kind: uniform
    low: 0.5
    high: 4.0
    reason: >-
      As d1_omega; up to 4 rad/s, still slow against the observer bandwidth k_d = 50 1/s.
  topology:
    register: A5
    key: topology
    kind: choice
    reason: >-
      Figure 1 is not legible: any leader-rooted graph on 3 followers with unit weights
      fits the text (Lemma 1 needs a directed spanning tree rooted at the leader). Edges are
      [receiver, sender, a_ij], pins are b_i.
    choices:
      - {label: "A5: L->1,3; 1->2; 2->3", edges: [[2, 1, 1.0], [3, 2, 1.0]], pins: [1.0, 0.0, 1.0]}
      - {label: "chain L->1->2->3", edges: [[2, 1, 1.0], [3, 2, 1.0]], pins: [1.0, 0.0, 0.0]}
      - {label: "star L->1,2,3", edges: [], pins: [1.0, 1.0, 1.0]}
      - {label: "tree L->1; 1->2,3", edges: [[2, 1, 1.0], [3, 1, 1.0]], pins: [1.0, 0.0, 0.0]}
      - {label: "chain with 3->2", edges: [[2, 1, 1.0], [3, 2, 1.0], [2, 3, 1.0]], pins: [1.0, 0.0, 0.0]}
      - {label: "ring L->1->2->3->1", edges: [[2, 1, 1.0], [3, 2, 1.0], [1, 3, 1.0]], pins: [1.0, 0.0, 0.0]}
      - {label: "L->2; 2->1,3", edges: [[1, 2, 1.0], [3, 2, 1.0]], pins: [0.0, 1.0, 0.0]}
  u_min_ratio:
    register: A6
    key: saturation.u_min
    kind: uniform
    low: -1.2
    high: -0.6
    scale: torque_demand
    reason: >-
      The paper reports saturation episodes after start-up, so the limits are of the order
      of the torque the leader demands; an absolute range means nothing without the plant's
      scale. 0.6-1.2 x the peak demand, which holds the A6 limits (about 0.8-0.9 x the
      22.7 N m peak of the default pendulum); above about 1 the input saturates only at
      start-up. Sampled apart from u_max: eq. (2) is asymmetric.
  u_max_ratio:
    register: A6
    key: saturation.u_max
    kind: uniform
    low: 0.6
    high: 1.2
    scale: torque_demand
    reason: As u_min_ratio, for the upper limit (eq. 2).
  r1:
    register: A7
    key: controller.r.0
    kind: loguniform
    low: 0.3
    high: 3.0
    reason: >-
      r_j enters only as theta_j / (2 r_j^2); designs in this literature use r of order 1
      (0.5-2); a decade around the A7 value.
  r2:
    register: A7
    key: controller.r.1
    kind: loguniform
    low: 0.3
    high: 3.0
    reason: As r1 (the same design freedom at order j = 2).
  theta0_1:
    register: A8
    key: controller.theta0.0
    kind: uniform
    low: 0.0
    high: 2.0
    reason: >-
      theta_hat(0) >= 0 (it estimates a squared norm); simulations in this literature start
      at 0 or small positive values.
  theta0_2:
    register: A8
    key: controller.theta0.1
    kind: uniform
    low: 0.0
    high: 2.0
    reason: As theta0_1, for the adaptive parameter of order j = 2.
  beta:
    register: A14
    key: controller.beta
    kind: choice
    choices: [0.5, 1.0]
    reason: The text says beta_i = 1, the parameter list beta = 0.5 (R6); both are sampled.
  T_p:
    register: A15
    key: baseline.T_p
    kind: uniform
    low: 1.5
    high: 5.0
    reason: >-
      Settling time of the stand-in's prescribed-time bound; of the order of the paper's own
      T_b = 3 s, which a fair comparison would use.
  g_pt:
    register: A15
    key: baseline.g_pt
    kind: uniform
    low: 0.2
    high: 0.8
    reason: >-
      Exponent g of sig^(1-g) + sig^(1+g) in predefined-time designs, 0 < g < 1; the ends
      are avoided (g -> 0 loses the fractional term, g -> 1 a sig^0 discontinuity).
  kappa:
    register: A15
    key: baseline.kappa
    kind: uniform
    low: 1.0
    high: 3.0
    reason: Order of the polynomial approach (1 - t/T_p)^kappa of F_p; 1 is linear, 2 the A15 value.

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
