"""Index layout of the compiled kernel's parameter, flag, state and output arrays.

Every index is derived from a list of names here, and the designs' own columns from the design
registry (:mod:`stppc.designs`), so the kernel, the problem builder and the readers agree and
no count is kept by hand. Plain Python (no numba): the module-level ints are compile-time
constants of the kernel, and the readers (figures, report) may import it without loading the
compiler.
"""

from __future__ import annotations

from ..designs import BENCHMARKED, REGISTRY
from ..model.leader_family import P_OFFSET
from ..model.leader_family import PARAMS as LEADER_PARAMS

__all__ = [
    "AGENT_COLUMNS",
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
    "BLOCK_INDEX",
    "CHANNEL",
    "CONTROLLERS",
    "DESIGNS",
    "FLAG",
    "FLAG_COLUMNS",
    "F_ADAPT",
    "F_AUX",
    "F_AUXTOP",
    "F_CTRL",
    "F_FFORM",
    "F_OBS",
    "F_OBSBASE",
    "F_SHIFT",
    "F_THETA",
    "GAIN",
    "GAIN_COLUMNS",
    "G_BL",
    "G_BU",
    "G_C",
    "G_GAMMA",
    "G_KCUB",
    "G_KD",
    "G_KLIN",
    "G_KSIN",
    "G_R",
    "G_SIGMA",
    "G_TH0",
    "G_X0",
    "NA",
    "NBLK",
    "NF",
    "NG",
    "NLEADER",
    "NS",
    "NSC",
    "NST",
    "SCALAR_CHANNELS",
    "SCEN",
    "SCEN_COLUMNS",
    "STATE_BLOCKS",
    "STATE_OFFSET",
    "STATUS_NAMES",
    "ST_AGENT",
    "ST_CODE",
    "ST_NSAMP",
    "ST_TIME",
    "S_AF",
    "S_KAPPA",
    "S_LAMP",
    "S_LEADER",
    "S_LKIND",
    "S_LOFF",
    "S_LOM",
    "S_LPH",
    "S_PTG",
    "S_TA",
    "S_TB",
    "S_TP",
    "channel_names",
    "n_channels",
    "n_states",
    "state_slices",
]

# ----------------------------------------------------------------------------- parameters
#: Columns of ``gains[b, i, j, :]`` per agent i and chain index j, shared by every design
#: (the plant's coefficients, the initial state, STPPC's gains), then each design's own.
CORE_GAINS = ("c", "gamma", "sigma", "r", "k_d", "b_l", "b_u", "k_sin", "k_lin", "k_cub",
              "x0", "theta0")
GAIN_COLUMNS = CORE_GAINS + tuple(c for d in REGISTRY for c in d.gains)
#: Columns of ``agent[b, i, :]`` (ptftc's actuator fault among them: the shared block applies
#: it).
AGENT_COLUMNS = ("tau", "beta", "F_0", "F_inf", "u_min", "u_max", "input_gain", "fault_rho",
                 "fault_bias")
#: Columns of ``scen[b, :]``: times, the leader, the shared bound and ptftc's terms (used by
#: the shared block), then each design's own.
CORE_SCEN = ("T_a", "T_b", "leader_kind", *(f"leader_{c}" for c in LEADER_PARAMS),
             "T_p", "g_pt", "kappa", "a_F")
SCEN_COLUMNS = CORE_SCEN + tuple(c for d in REGISTRY for c in d.scen)
#: Columns of ``flags[b, :]`` (int64): the design's code, STPPC's switches and readings, then
#: each design's own.
CORE_FLAGS = ("design", "observer", "aux", "shift", "aux_top", "observer_base",
              "theta_placement", "adaptive_form", "F_form")
FLAG_COLUMNS = CORE_FLAGS + tuple(c for d in REGISTRY for c in d.flags)

GAIN = {name: k for k, name in enumerate(GAIN_COLUMNS)}
AGENT = {name: k for k, name in enumerate(AGENT_COLUMNS)}
SCEN = {name: k for k, name in enumerate(SCEN_COLUMNS)}
FLAG = {name: k for k, name in enumerate(FLAG_COLUMNS)}
NG, NA, NS, NF = len(GAIN), len(AGENT), len(SCEN), len(FLAG)

(G_C, G_GAMMA, G_SIGMA, G_R, G_KD, G_BL, G_BU, G_KSIN, G_KLIN, G_KCUB, G_X0,
 G_TH0) = (GAIN[c] for c in CORE_GAINS)
(A_TAU, A_BETA, A_F0, A_FINF, A_UMIN, A_UMAX, A_GU, A_RHO,
 A_UBAR) = (AGENT[c] for c in AGENT_COLUMNS)
(S_TA, S_TB, S_LKIND, S_TP, S_PTG, S_KAPPA, S_AF) = (
    SCEN[c] for c in ("T_a", "T_b", "leader_kind", "T_p", "g_pt", "kappa", "a_F"))
#: The leader's packed parameters (:data:`stppc.model.leader_family.PARAMS`) are
#: ``scen[S_LEADER:S_LEADER + NLEADER]``; the first term's amplitude, frequency, phase and the
#: offset (the paper's sinusoid) also by name.
S_LEADER, NLEADER = SCEN[f"leader_{LEADER_PARAMS[0]}"], len(LEADER_PARAMS)
S_LAMP, S_LOM, S_LPH, S_LOFF = S_LEADER, S_LEADER + 1, S_LEADER + 2, S_LEADER + P_OFFSET
(F_CTRL, F_OBS, F_AUX, F_SHIFT, F_AUXTOP, F_OBSBASE, F_THETA, F_ADAPT,
 F_FFORM) = (FLAG[c] for c in CORE_FLAGS)

#: ``status[b, :]``: code, time, agent, number of valid samples.
STATUS_COLUMNS = ("code", "time", "agent", "n_samples")
ST_CODE, ST_TIME, ST_AGENT, ST_NSAMP = range(len(STATUS_COLUMNS))
NST = len(STATUS_COLUMNS)
STATUS_NAMES = {0: "ok", 1: "singular", 2: "diverged"}

#: Registry of the designs (``controller.name`` -> the kernel's ``flags[F_CTRL]`` value, its
#: position in :data:`stppc.designs.REGISTRY`): one compiled kernel runs every design, so a
#: batch may mix them.
CONTROLLERS = {d.name: code for code, d in enumerate(REGISTRY)}
#: Designs benchmarked against each other (``controller=<name>``; open_loop is a fixture).
DESIGNS = BENCHMARKED

# ----------------------------------------------------------------------------- state
#: Per-agent state blocks of system order n and their sizes ``a n + b`` as (a, b): x (n),
#: w_f (n - 1), f (n), theta (n), L (n), U (n), L_top (1), U_top (1).
STATE_BLOCKS = (("x", (1, 0)), ("w_f", (1, -1)), ("f", (1, 0)), ("theta", (1, 0)),
                ("L", (1, 0)), ("U", (1, 0)), ("L_top", (0, 1)), ("U_top", (0, 1)))


def _offsets() -> tuple[dict, tuple[int, int]]:
    off, a, b = {}, 0, 0
    for name, (sa, sb) in STATE_BLOCKS:
        off[name] = (a, b)
        a, b = a + sa, b + sb
    return off, (a, b)


#: Offset of each state block in an agent's row as (a, b): ``a n + b``.
STATE_OFFSET, _STATE_SIZE = _offsets()
_NS_A, _NS_B = _STATE_SIZE


def n_states(n):
    """State size per agent, ``6 n + 1`` (the blocks of :data:`STATE_BLOCKS`); compiled
    into the kernel as well."""
    return _NS_A * n + _NS_B


def state_slices(n: int) -> dict:
    """Per-agent state slots of system order ``n`` by name."""
    out = {}
    for name, (sa, sb) in STATE_BLOCKS:
        a, b = STATE_OFFSET[name]
        start = a * n + b
        out[name] = slice(start, start + sa * n + sb)
    return out


# ----------------------------------------------------------------------------- outputs
#: Scalar output channels, then per-order blocks (``<block>_<j>``, j = 1..n).
SCALAR_CHANNELS = ["y", "y_leader", "zeta", "eta", "lower", "upper", "v", "u", "saturated",
                   "F", "T", "s", "margin"]
NSC = len(SCALAR_CHANNELS)
CHANNEL = {name: k for k, name in enumerate(SCALAR_CHANNELS)}
BLOCKS = ["x", "d_hat", "d_true", "L", "U", "theta", "Q", "alpha"]
NBLK = len(BLOCKS)
#: Block ``name`` starts at channel ``NSC + BLOCK_INDEX[name] * n``.
BLOCK_INDEX = {name: k for k, name in enumerate(BLOCKS)}


def channel_names(n: int) -> list[str]:
    """Names of the output channels, in kernel order."""
    names = list(SCALAR_CHANNELS)
    for blk in BLOCKS:
        names += [f"{blk}_{j + 1}" for j in range(n)]
    return names


def n_channels(n):
    """Output channels per agent of system order ``n``; compiled into the kernel as well."""
    return NSC + NBLK * n
