"""Index layout of the compiled kernel's parameter, flag, state and output arrays.

Kept in one place so the kernel, the builder and the readers agree. Module-level ints are
compile-time constants for numba.
"""

from __future__ import annotations

from numba import njit

__all__ = [
    "A_BETA",
    "A_F0",
    "A_FINF",
    "A_GU",
    "A_RHO",
    "A_TAU",
    "A_UBAR",
    "A_UMAX",
    "A_UMIN",
    "BLOCKS",
    "CONTROLLERS",
    "C_AWBS",
    "C_LCPPC",
    "C_OPEN",
    "C_PTFTC",
    "C_STPPC",
    "DESIGNS",
    "F_ADAPT",
    "F_AUX",
    "F_AUXTOP",
    "F_CTRL",
    "F_FFORM",
    "F_LAMFORM",
    "F_OBS",
    "F_OBSBASE",
    "F_SHIFT",
    "F_THETA",
    "G_BL",
    "G_BU",
    "G_C",
    "G_GAMMA",
    "G_K",
    "G_KCUB",
    "G_KD",
    "G_KLIN",
    "G_KSIN",
    "G_R",
    "G_RHO0",
    "G_RHOINF",
    "G_SIGMA",
    "G_TH0",
    "G_X0",
    "NA",
    "NBLK",
    "NF",
    "NG",
    "NS",
    "NSC",
    "NST",
    "SCALAR_CHANNELS",
    "STATUS_NAMES",
    "ST_AGENT",
    "ST_CODE",
    "ST_NSAMP",
    "ST_TIME",
    "S_AF",
    "S_CLAM",
    "S_KAPPA",
    "S_LAMP",
    "S_LOFF",
    "S_LOM",
    "S_LPH",
    "S_MU",
    "S_PTG",
    "S_RHOL",
    "S_TA",
    "S_TB",
    "S_TP",
    "channel_names",
    "n_channels",
    "n_states",
    "state_slices",
]

# gains[b, i, j, :] per agent i and chain index j (G_K, G_RHO0, G_RHOINF: lcppc's k_j and
# rho_j(0), rho_j,inf; the level-1 entries of G_RHO0, G_RHOINF are unused, level 1 uses F_0, F_inf)
(G_C, G_GAMMA, G_SIGMA, G_R, G_KD, G_BL, G_BU, G_KSIN, G_KLIN, G_KCUB, G_X0, G_TH0, G_K, G_RHO0,
 G_RHOINF) = range(15)
NG = 15
# agent[b, i, :]
A_TAU, A_BETA, A_F0, A_FINF, A_UMIN, A_UMAX, A_GU, A_RHO, A_UBAR = range(9)
NA = 9
# scen[b, :] (S_RHOL: lcppc's decay rate l; S_CLAM, S_MU: awbs's c_lambda and mu)
S_TA, S_TB, S_LAMP, S_LOM, S_LPH, S_LOFF, S_TP, S_PTG, S_KAPPA, S_AF, S_RHOL, S_CLAM, S_MU = range(13)
NS = 13
# flags[b, :] (F_LAMFORM: awbs's form of the auxiliary system)
F_CTRL, F_OBS, F_AUX, F_SHIFT, F_AUXTOP, F_OBSBASE, F_THETA, F_ADAPT, F_FFORM, F_LAMFORM = range(10)
NF = 10
# status[b, :]: code, time, agent, number of valid samples
ST_CODE, ST_TIME, ST_AGENT, ST_NSAMP = range(4)
NST = 4
STATUS_NAMES = {0: "ok", 1: "singular", 2: "diverged"}

#: Registry of the designs (``controller.name`` -> the kernel's F_CTRL value). Every design runs
#: in the same compiled kernel, so a batch may mix them; docs/EXTENDING.md says how to add one.
CONTROLLERS = {"stppc": 0, "ptftc": 1, "open_loop": 2, "lcppc": 3, "awbs": 4}
#: F_CTRL values of the designs the kernel branches on (compile-time constants).
C_STPPC, C_PTFTC, C_OPEN, C_LCPPC, C_AWBS = (CONTROLLERS[k] for k in
                                            ("stppc", "ptftc", "open_loop", "lcppc", "awbs"))
#: Designs benchmarked against each other (``controller=<name>``; open_loop is a test fixture).
DESIGNS = ("stppc", "ptftc", "lcppc", "awbs")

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
    """Per-agent state slots of system order ``n`` (6n + 1 states) by name."""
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
    """Output channels per agent of system order ``n``."""
    return NSC + NBLK * n
