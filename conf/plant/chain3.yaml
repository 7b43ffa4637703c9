# A third-order strict-feedback chain of eq. (1): h_j = k_sin_j sin(x_1) + k_lin_j x_j + k_cub_j x_j^3.
kind: chain
order: 3
k_sin: [0.0, 0.5, -1.0]
k_lin: [0.0, -0.2, -1.0]
k_cub: [0.0, 0.0, -0.1]
input_gain: 1.0
