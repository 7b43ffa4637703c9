# The unknowns of the assumptions register that the robustness design samples, one entry
# each: register id, config key, distribution, range, reason. Selected by conf/robustness.yaml
# as robustness.parameters and by conf/frontier.yaml as frontier.unknowns (the frontier
# samples the same unknowns the same way; its margins replace the limit entries).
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
