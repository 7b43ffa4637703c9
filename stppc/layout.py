"""Index layout of the compiled kernel's parameter, flag, state and output arrays.

Kept in one place so the kernel, the builder and the readers agree. Module-level ints are
compile-time constants for numba.
"""

from __future__ import annotations

from numba import njit

# gains[b, i, j, :] per agent i and chain index j
G_C, G_GAMMA, G_SIGMA, G_R, G_KD, G_BL, G_BU, G_KSIN, G_KLIN, G_KCUB, G_X0, G_TH0 = range(12)
NG = 12
# agent[b, i, :]
A_TAU, A_BETA, A_F0, A_FINF, A_UMIN, A_UMAX, A_GU, A_RHO, A_UBAR = range(9)
NA = 9
# scen[b, :]
S_TA, S_TB, S_LAMP, S_LOM, S_LPH, S_LOFF, S_TP, S_PTG, S_KAPPA, S_AF = range(10)
NS = 10
# flags[b, :]
F_CTRL, F_OBS, F_AUX, F_SHIFT, F_AUXTOP, F_OBSBASE, F_THETA, F_ADAPT, F_FFORM = range(9)
NF = 9
# status[b, :]: code, time, agent, number of valid samples
ST_CODE, ST_TIME, ST_AGENT, ST_NSAMP = range(4)
NST = 4
STATUS_NAMES = {0: "ok", 1: "singular", 2: "diverged"}

CONTROLLERS = {"stppc": 0, "ptftc": 1, "open_loop": 2}

# scalar output channels, then per-order blocks
SCALAR_CHANNELS = ["y", "y_leader", "zeta", "eta", "lower", "upper", "v", "u", "saturated",
                   "F", "T", "s", "margin"]
NSC = len(SCALAR_CHANNELS)
BLOCKS = ["x", "d_hat", "d_true", "L", "U", "theta", "Q", "alpha"]
NBLK = 8


@njit(cache=True)
def n_states(n):
    """State size per agent: x (n), w_f (n-1), f (n), theta (n), L (n), U (n), L_top, U_top."""
    return 6 * n + 1


def state_slices(n: int) -> dict:
    return {
        "x": slice(0, n),
        "w_f": slice(n, 2 * n - 1),
        "f": slice(2 * n - 1, 3 * n - 1),
        "theta": slice(3 * n - 1, 4 * n - 1),
        "L": slice(4 * n - 1, 5 * n - 1),
        "U": slice(5 * n - 1, 6 * n - 1),
        "L_top": slice(6 * n - 1, 6 * n),
        "U_top": slice(6 * n, 6 * n + 1),
    }


def channel_names(n: int) -> list[str]:
    """Names of the output channels, in kernel order."""
    names = list(SCALAR_CHANNELS)
    for blk in BLOCKS:
        names += [f"{blk}_{j + 1}" for j in range(n)]
    return names


@njit(cache=True)
def n_channels(n):
    return NSC + NBLK * n
