"""trajbench: optimal static-feedback synthesis and trajectory optimisation.

The Python face of the trajbench Rust library. Every number comes from the same Rust
calls as the ``trajbench`` command line (the two agree to the bit); this module only
converts NumPy arrays in and out and shapes the results.

>>> import trajbench
>>> p = trajbench.Problem.load("problems/paper-openloop.toml")
>>> p.evaluate(0).J                       # the cost of the zero gain
>>> d = p.synthesize(method="bfgs")       # a static gain
>>> d.K, d.J, d.termination, d.log["J"]

The problem definition (plant, output feedback, cost, horizon, J_inf) is
``docs/problem.md`` of the repository.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Any, Callable, Dict, List, Optional, Sequence, Tuple, Union

import numpy as np

from . import _native
from ._native import Error

__all__ = [
    "Error",
    "Interrupted",
    "Problem",
    "Evaluation",
    "StartEvaluation",
    "Design",
    "OpenLoop",
    "Nonlinear",
    "NonlinearDesign",
    "sweep",
]

ArrayLike = Union[np.ndarray, Sequence[Sequence[float]], float, int]


class Interrupted(KeyboardInterrupt):
    """Ctrl-C during a long call: its runs stopped after their current iteration.

    ``result`` holds what was reached, as the call returns it when it finishes: a
    :class:`Design` from :meth:`Problem.synthesize` (also as ``design``; the gain, the
    cost and the log so far), an :class:`OpenLoop` from :meth:`Problem.openloop`, the rows
    of :meth:`Problem.compare` and the records of :func:`sweep` (each interrupted run with
    termination ``interrupted``; a sweep's designs not begun are left out), the row of
    :meth:`Problem.benchmark` (its phase in progress with termination ``interrupted``); from a
    :class:`Nonlinear` plant, the :class:`NonlinearDesign` (also as ``design``) or the
    dict of ``transcription`` and ``ddp``.
    """

    def __init__(self, result: Any):
        design = isinstance(result, (Design, NonlinearDesign))
        super().__init__(f"interrupted: what was reached is in .{'design' if design else 'result'}")
        self.result = result
        #: The design so far (synthesize), else None.
        self.design = result if design else None


@dataclass(frozen=True)
class StartEvaluation:
    """The cost of a gain on one start."""

    index: int
    J: float
    parts: Dict[str, float]
    #: Step at which the closed loop diverged (None: it did not).
    diverged_at: Optional[int]
    #: J_inf of this start (infinite-horizon evaluations only).
    J_inf: Optional[float] = None


@dataclass(frozen=True)
class Evaluation:
    """The cost of a gain: J (the mean over the starts) and its parts, per start.

    For an infinite-horizon problem ``J`` is J_inf; ``J_inf`` is set whenever it was
    evaluated (``unstable`` then says whether A - B K C is not Hurwitz, ``abscissa``
    is its spectral abscissa). For a nonlinear plant (``[dynamics]``) ``J`` is through
    the plant and ``J_linearised`` is the same gain's J_h on its linearisation.
    """

    J: float
    parts: Dict[str, float]
    starts: List[StartEvaluation]
    diverged: bool
    J_inf: Optional[float] = None
    abscissa: Optional[float] = None
    unstable: Optional[bool] = None
    J_linearised: Optional[float] = None


def _log_frame(log: Dict[str, list]):
    """The log as a pandas DataFrame when pandas is installed, else a dict of arrays."""
    try:
        import pandas as pd  # noqa: PLC0415
    except ImportError:
        return {k: (np.asarray(v) if k != "note" else list(v)) for k, v in log.items()}
    return pd.DataFrame(log)


@dataclass(frozen=True)
class Design:
    """A designed static gain and how it was found (``trajbench synthesize``)."""

    #: The gain (nu, ny).
    K: np.ndarray
    #: J_h of the gain on its design starts (mean), and its parts.
    J: float
    parts: Dict[str, float]
    #: Why the run stopped: cost_change, gradient_norm, max_iterations, interrupted, ...
    termination: str
    #: One row per iteration: iteration, J, gradient_norm, step_norm, evaluations,
    #: diverged_trials, seconds, note (a DataFrame with pandas, else a dict of arrays).
    log: Any
    #: summary.json of the command line: counts, closed-loop facts, held-out cost,
    #: J_inf, the certificate, the settings (stopping tests and ``solver`` constants).
    summary: Dict[str, Any]
    J_inf: Optional[float] = None

    @property
    def iterations(self) -> int:
        return int(self.summary["iterations"])

    @property
    def seconds(self) -> float:
        return float(self.summary["seconds"])

    @property
    def closed_loop(self) -> Dict[str, float]:
        """Spectral abscissa / radius of the closed loop (all and excited states)."""
        return self.summary["closed_loop"]

    @property
    def certificate(self) -> Optional[Dict[str, Any]]:
        """Gradient, Hessian eigenvalues and verdict (``synthesize(certify=True)``)."""
        return self.summary.get("certificate")


@dataclass(frozen=True)
class OpenLoop:
    """An optimised open-loop input of one start (``trajbench openloop``)."""

    J: float
    parts: Dict[str, float]
    #: Inputs (steps+1, nu) and the states they produce (steps+1, nx).
    inputs: np.ndarray
    states: np.ndarray
    log: Any
    #: ``summary.json``'s facts, among them ``rounding_sensitivity`` (the relative change
    #: of J when the inputs and the start move by one rounding unit) and, above 1e-6, a
    #: ``warning`` that J is not reproducible in its printed digits.
    summary: Dict[str, Any]
    #: ``ddp`` only: the time-varying gains K_k (steps+1, nu, nx) of the law
    #: u_k = inputs[k] - K_k (x_k - states[k]); None for the other methods.
    gains: Optional[np.ndarray] = None


def _matrix(x, what: str) -> Any:
    """A matrix keyword as rows of floats for the problem builder (None stays None)."""
    if x is None:
        return None
    if isinstance(x, dict):  # {"file": ...} or {"factor": ...}
        return x
    a = np.asarray(x, dtype=np.float64)
    if a.ndim == 0:
        return float(a)
    return a.tolist()


def _prune(d: dict) -> dict:
    return {k: (_prune(v) if isinstance(v, dict) else v) for k, v in d.items() if v is not None}


class Problem:
    """A validated problem: a plant (or robot team), starts, a cost and a horizon.

    Make one with :meth:`load` (a problem file), :meth:`lti` (any linear plant from
    arrays), :meth:`team` (a robot team from keywords) or :meth:`from_dict` (a dict
    shaped like a problem file). Errors raise :class:`trajbench.Error` (a ValueError)
    with the command line's one-line message.
    """

    def __init__(self, native: "_native.Problem"):
        self._p = native

    # construction -------------------------------------------------------------
    @classmethod
    def load(cls, path: Union[str, os.PathLike]) -> "Problem":
        """Reads and validates a problem file (TOML)."""
        return cls(_native.Problem.load(os.fspath(path)))

    @classmethod
    def from_dict(cls, spec: dict, source: str = "Problem.from_dict", base: Union[str, os.PathLike] = ".") -> "Problem":
        """A problem from a dict with the keys of a problem file (``name``, ``plant`` or
        ``model`` + ``formation``, ``starts``, ``cost``, ``time``, ``synthesis``).
        Arrays may be NumPy arrays; ``{"file": "A.csv"}`` entries are relative to
        ``base``."""
        return cls(_native.Problem.from_value(_prune(spec), source, os.fspath(base)))

    @classmethod
    def lti(
        cls,
        A=None,
        B=None,
        C=None,
        *,
        Ad=None,
        Bd=None,
        Q=1.0,
        R=1.0,
        N=None,
        S=None,
        starts=None,
        X0=None,
        holdout=None,
        horizon: Union[float, str] = 20.0,
        step: float = 0.01,
        x_e=None,
        u_e=None,
        mask=None,
        name: str = "lti",
        rule: Optional[str] = None,
        tol: Optional[float] = None,
        max_iter: Optional[int] = None,
    ) -> "Problem":
        """Any linear plant: ``dx/dt = A x + B u`` (or ``x+ = Ad x + Bd u``), output
        ``y = C x`` (default C = I), law ``u = u_e - K (C x - C x_e)``.

        ``starts``: initial states, one row per start; or ``X0``: a matrix whose columns
        are the deviations ``x0 - x_e``. ``Q``, ``R``, ``S``: a number (c I), a diagonal
        or a matrix; ``N`` the cross weight (nx, nu). ``horizon``: seconds or
        ``"infinite"`` (J_inf). ``mask``: 0/1 or bool array (nu, ny) of the free gain
        entries. Errors name the keyword (``Q (cost.state)``).
        """
        if starts is None and X0 is None:
            raise Error("Problem.lti: starts: expected `starts` (rows of initial states) or `X0` (columns of x0 - x_e)")
        if starts is not None and X0 is not None:
            raise Error("Problem.lti: starts: give `starts` or `X0`, not both")
        groups = [{"kind": "states", "states": _matrix(starts, "starts")}] if starts is not None else [{"kind": "columns", "matrix": _matrix(X0, "X0")}]
        spec = {
            "name": name,
            "plant": {
                "a": _matrix(A, "A"),
                "b": _matrix(B, "B"),
                "ad": _matrix(Ad, "Ad"),
                "bd": _matrix(Bd, "Bd"),
                "c": _matrix(C, "C"),
                "x_e": None if x_e is None else np.asarray(x_e, dtype=np.float64).ravel().tolist(),
                "u_e": None if u_e is None else np.asarray(u_e, dtype=np.float64).ravel().tolist(),
            },
            "starts": groups,
            "holdout": [] if holdout is None else [{"kind": "states", "states": _matrix(holdout, "holdout")}],
            "cost": {
                "state": _matrix(Q, "Q"),
                "input": _matrix(R, "R"),
                "cross": _matrix(N, "N"),
                "terminal": _matrix(S, "S"),
            },
            "time": {"horizon": horizon if isinstance(horizon, str) else float(horizon), "step": float(step)},
            "synthesis": {
                "mask": None if mask is None else np.asarray(mask, dtype=np.float64).tolist(),
                "rule": rule,
                "tolerance": None if tol is None else float(tol),
                "max_iter": max_iter,
            },
        }
        try:
            return cls.from_dict(spec, source="Problem.lti")
        except Error as e:
            raise Error(_keyword_names(str(e))) from None

    @classmethod
    def team(
        cls,
        *,
        robots: int,
        dim: int,
        mass,
        damping,
        stiffness,
        edges,
        goal,
        starts: List[dict],
        state,
        input,
        rigidity,
        terminal=None,
        edge_length: Optional[dict] = None,
        horizon: float = 20.0,
        step: float = 0.01,
        variant: Optional[str] = None,
        name: str = "team",
        synthesis: Optional[dict] = None,
        **model,
    ) -> "Problem":
        """A robot team carrying an object (the paper's problem; keys as in a problem
        file's ``[model]``, ``[formation]``, ``[[starts]]`` and ``[cost]``): e.g.
        ``edges="ring"``, ``goal={"shape": "polygon", "center": [0, 0], "radius": 1}``,
        ``starts=[{"kind": "centroids", "centroids": [[2, 1]]}]``."""
        spec = {
            "name": name,
            "model": dict({"robots": robots, "dim": dim, "variant": variant, "mass": mass, "damping": damping, "stiffness": stiffness}, **model),
            "formation": {"edges": edges, "goal": goal},
            "starts": starts,
            "cost": {"state": _matrix(state, "state"), "input": _matrix(input, "input"), "terminal": _matrix(terminal, "terminal"), "rigidity": rigidity, "edge_length": edge_length},
            "time": {"horizon": float(horizon), "step": float(step)},
            "synthesis": synthesis or {},
        }
        return cls.from_dict(spec, source="Problem.team")

    # facts ----------------------------------------------------------------------
    name = property(lambda self: self._p.name, doc="The problem's name.")
    nx = property(lambda self: self._p.nx, doc="States.")
    nu = property(lambda self: self._p.nu, doc="Inputs.")
    ny = property(lambda self: self._p.ny, doc="Outputs (nx for state feedback).")
    steps = property(lambda self: self._p.steps, doc="Grid steps T/h of the finite horizon.")
    step = property(lambda self: self._p.step, doc="Time step h.")
    horizon = property(lambda self: self._p.horizon, doc="T in seconds (inf for J_inf problems).")
    infinite = property(lambda self: self._p.infinite, doc="True for a J_inf problem.")
    has_dynamics = property(
        lambda self: self._p.has_dynamics,
        doc="True when the file's plant is nonlinear ([dynamics]): every method runs through it (J_inf refuses it), and :meth:`nonlinear` is the plant itself.",
    )
    cost_names = property(lambda self: self._p.cost_names, doc="Names of the cost parts.")
    starts = property(lambda self: self._p.starts, doc="Design starts, one row each.")
    holdout = property(lambda self: self._p.holdout, doc="Held-out starts, one row each.")
    mask = property(lambda self: self._p.mask, doc="Free gain entries (nu, ny), None = all.")
    structure = property(
        lambda self: self._p.structure,
        doc='The gain structure: "symmetric" (a team\'s tied blocks), "mask" or "full".',
    )
    description = property(lambda self: self._p.description, doc="The plant in one line.")

    def with_structure(self, name: str) -> "Problem":
        """The same problem with another gain structure (what ``--mask`` does):
        ``"full"``, or for a robot team ``"graph"`` (the decentralised mask) or
        ``"symmetric"`` (every robot's own block one matrix, every block on another
        robot's states another; docs/problem.md §3)."""
        return Problem(self._p.with_structure(name))

    def with_all_state_products(self, on: bool = True) -> "Problem":
        """The same problem with every Hessian-vector product on all states (what
        ``--all-state-products`` does), or with ``on=False`` on the states its base pass
        reaches (the default: a planar formation leaves a third out). The products agree
        to round-off; on a stiff problem a second-order method may take another path."""
        return Problem(self._p.with_all_state_products(on))

    def with_solver(self, table: dict) -> "Problem":
        """The same problem with another ``[solver]`` table, given as a dict shaped like
        the problem file's, e.g. ``{"newton_tr": {"max_cg": 100}, "memory": 5}`` (keys
        in problems/README.md; absent keys take the methods' defaults). Every value is
        checked now, as from a file; ``synthesize``'s keywords still win over it."""
        return Problem(self._p.with_solver(table))

    @property
    def gain_shape(self) -> Tuple[int, int]:
        return (self.nu, self.ny)

    def __repr__(self) -> str:
        return f"Problem({self.name!r}: {self.description})"

    def initial_gain(self) -> np.ndarray:
        """The problem file's initial gain."""
        return self._p.initial_gain()

    def lqr_gain(self) -> np.ndarray:
        """The discrete LQR gain (least-squares fit K C ~ K_lqr for output feedback), masked."""
        return self._p.named_gain("lqr")

    # evaluation -------------------------------------------------------------------
    def _gain(self, K: ArrayLike) -> np.ndarray:
        k = np.asarray(K, dtype=np.float64)
        if k.ndim == 0:
            if float(k) != 0.0:
                raise Error(f"K: expected a ({self.nu}, {self.ny}) array or 0 (the zero gain), found the number {float(k)}")
            return np.zeros((self.nu, self.ny))
        if k.ndim != 2:
            raise Error(f"K: expected {self.nu}x{self.ny} (inputs x outputs), found an array of {k.ndim} dimensions")
        return k

    def evaluate(self, K: ArrayLike, start: Optional[int] = None, infinite: bool = False) -> Evaluation:
        """J of gain K (``trajbench eval``): the mean over the design starts, or start
        ``start`` only; ``infinite=True`` also evaluates J_inf (continuous LQ plants).
        ``K`` = 0 is the zero gain. Through a ``[dynamics]`` plant's formulas, with its
        linearisation's J beside it (``J_linearised``)."""
        r = self._p.evaluate(self._gain(K), start, infinite)
        names = self._p.cost_names
        inf = r.get("start_J_inf")
        if "parts" in r:
            starts = [
                StartEvaluation(i, j, dict(zip(names, parts)), at, None if inf is None else inf[n])
                for n, (i, j, parts, at) in enumerate(zip(r["indices"], r["start_J"], r["start_parts"], r["diverged_at"]))
            ]
            parts, diverged = dict(zip(names, r["parts"])), r["diverged"]
        else:
            starts = [StartEvaluation(i, v, {}, None, v) for i, v in zip(r["indices"], inf)]
            parts, diverged = {}, bool(r["unstable"])
        return Evaluation(
            r["J"], parts, starts, diverged, r.get("J_inf"), r.get("abscissa"), r.get("unstable"), r.get("J_linearised")
        )

    def gradient(self, K: ArrayLike, start: Optional[int] = None) -> np.ndarray:
        """dJ/dK (nu, ny) over every entry (masked entries included): of J_h, or of
        J_inf for an infinite-horizon problem."""
        return self._p.gradient(self._gain(K), start)[1]

    def hessian_product(
        self, K: ArrayLike, V: ArrayLike, start: Optional[int] = None, gauss_newton: bool = False
    ) -> np.ndarray:
        """H V (nu, ny): the Hessian of J at K (J_h, or J_inf for an infinite-horizon
        problem; over every entry of K, as ``gradient``) times the direction V, exact
        (forward-over-adjoint, or two more Lyapunov solves for J_inf) or, with
        ``gauss_newton=True``, the second-order methods' Gauss-Newton model."""
        return self._p.hessian_product(self._gain(K), self._gain(V), start, gauss_newton)[1]

    def cost_and_gradient(self, K: ArrayLike, start: Optional[int] = None) -> Tuple[float, np.ndarray]:
        """J and dJ/dK in one pass."""
        return self._p.gradient(self._gain(K), start)

    def simulate(self, K: ArrayLike, start: int = 0) -> Tuple[np.ndarray, np.ndarray]:
        """The closed loop from design start ``start``: states (steps+1, nx) and inputs
        (steps+1, nu), absolute, at times ``np.arange(steps+1) * step``."""
        return self._p.simulate(self._gain(K), start)

    def times(self) -> np.ndarray:
        """The grid 0, h, ..., T."""
        return np.arange(self.steps + 1) * self.step

    # design -------------------------------------------------------------------------
    def synthesize(
        self,
        method: str = "bfgs",
        init: Union[None, str, ArrayLike] = None,
        start: Optional[int] = None,
        tol: Optional[float] = None,
        rule: Optional[str] = None,
        gradient_tol: Optional[float] = None,
        max_iter: Optional[int] = None,
        time_limit: Optional[float] = None,
        memory: Optional[int] = None,
        line_search: Optional[str] = None,
        scale: Optional[str] = None,
        then_infinite: bool = False,
        certify: bool = False,
        escapes: Optional[int] = None,
        callback: Optional[Callable[[dict], Optional[bool]]] = None,
    ) -> Design:
        """Designs a static gain (``trajbench synthesize``).

        ``method``: bb, sd, lbfgs, bfgs, lbfgs-inplace, newton-tr, gauss-newton.
        ``init``: None (the problem's initial gain), ``"zero"``, ``"lqr"``,
        ``"relaxation"`` or an array. ``tol``/``rule``/``max_iter`` default to the
        problem's; ``time_limit`` (seconds) ends the run after the iteration that passes
        it (termination ``time_limit``). ``callback(record)`` sees every iteration (a dict: iteration, J,
        gradient_norm, ...); returning True or raising StopIteration stops the run,
        which then ends with termination ``interrupted``. Ctrl-C stops after the
        current iteration and raises :class:`Interrupted` with the design so far.
        ``certify=True`` certifies the design and restarts it from a saddle along its
        negative curvature at most ``escapes`` times (default 3; the summary's
        ``escapes`` lists them). Ctrl-C during a certificate stops it before its next
        Hessian-vector product and raises :class:`Interrupted` with the design, whose
        summary then has ``certificate`` None and ``certificate_error`` saying why; a
        callback's stop ends the certificate too. With ``certify=True`` Ctrl-C is seen
        within 50 ms rather than after the current iteration. ``rule="stationary"`` (the default of a problem that
        names no rule) stops at ``|g| <= tol max(|g_0| min(J/J_0, 1), |J|/max(1, |K|))``
        (the gradient relative to the first or to the cost's own scale) or when the cost stops
        falling over 50 iterations. ``scale="log"`` lets the minimiser see ``ln J``
        instead of ``J`` (the same minimisers; the log, the rules and the result stay in
        ``J``): for plants whose cost spans tens of decades from the initial gain, such
        as an unstable plant from K = 0. Default: the problem's ``solver.scale``.
        """
        if init is not None and not isinstance(init, str):
            init = self._gain(init)
        r = self._p.synthesize(method, init, start, tol, rule, gradient_tol, max_iter, time_limit, memory, line_search, scale, then_infinite, certify, escapes, callback)
        d = Design(
            K=r["K"],
            J=r["J"],
            parts=dict(zip(self._p.cost_names, r["parts"])),
            termination=r["termination"],
            log=_log_frame(r["log"]),
            summary=r["summary"],
            J_inf=r.get("J_inf"),
        )
        if r["interrupted"]:
            raise Interrupted(d)
        return d

    def certify(
        self, K: ArrayLike, start: Optional[int] = None, gradient_tol: float = 1e-6, infinite: bool = False
    ) -> Dict[str, Any]:
        """What gain K is (``trajbench certify``): gradient, Hessian eigenvalues on the
        non-flat entries and a verdict (local minimum, saddle, scaling descent, not
        stationary). ``infinite=True`` certifies it on J_inf (``certify --infinite``;
        always on an infinite-horizon problem)."""
        return self._p.certify(self._gain(K), start, gradient_tol, infinite)

    def benchmark(self, seconds: float = 30.0, scale: Optional[str] = None) -> Dict[str, Any]:
        """The COMPleib benchmark of this system (``trajbench benchmark``; a continuous
        LQ problem, such as the files in ``problems/compleib``): a design on J_h from
        K = 0, then one on J_inf from the best stabilising start, against the full-state
        LQR bound, each phase at most ``seconds``; ``scale``: ``"log"`` (the default) or
        ``"linear"``. Returns the system's row of ``benchmark.csv`` as a dict (``j_h``,
        ``j_inf``, ``lqr_bound``, ``ratio``, ``verdict``: ``global minimum`` at the bound,
        else the J_inf design's certificate, ...; ``error`` says why a system failed),
        with the designs' gains ``K_h`` and ``K_inf`` (None where there is no such design).
        Ctrl-C stops the phase in progress after its current iteration and raises
        :class:`Interrupted` with the row reached."""
        return _raise_if_interrupted(self._p.benchmark(seconds, scale))

    def openloop(
        self,
        method: str = "transcription",
        start: int = 0,
        init: str = "zero",
        tol: Optional[float] = None,
        max_iter: int = 20_000,
        memory: int = 5,
        solver: str = "lbfgs-inplace",
        coordinates: str = "inputs",
        hessian: str = "gauss-newton",
        rule: Optional[str] = None,
    ) -> OpenLoop:
        """The optimised open-loop input of start ``start`` (``trajbench openloop``):
        ``transcription`` (Gauss-Newton SQP on Clarabel), ``shooting``, or ``ddp``
        (iLQR with ``hessian`` = ``gauss-newton`` or ``exact`` stage Hessians, which
        also returns its time-varying gains). ``init``: ``zero`` inputs, the
        ``relaxation`` (the Gauss-Newton QP) or, on a linear plant, ``lqr`` (the
        finite-horizon LQR loop of the quadratic terms). ``rule``: shooting's stopping rule
        (``stationary``, the default, ``rel`` or ``abs``; ``openloop --rule``). Ctrl-C
        stops the run after its current iteration and raises :class:`Interrupted` with
        the inputs reached."""
        r = self._p.openloop(method, start, init, tol, max_iter, memory, solver, coordinates, hessian, rule)
        gains = None if r.get("gains") is None else np.asarray(r["gains"], dtype=np.float64)
        o = OpenLoop(
            r["J"], dict(zip(self._p.cost_names, r["parts"])), r["inputs"], r["states"], _log_frame(r["log"]), r["summary"], gains
        )
        if r["interrupted"]:
            raise Interrupted(o)
        return o

    def nonlinear(
        self,
        f: Optional[Callable[[np.ndarray, np.ndarray], ArrayLike]] = None,
        jacobians: Optional[Callable[[np.ndarray, np.ndarray], Tuple[ArrayLike, ArrayLike]]] = None,
        substeps: int = 1,
        hessian: Optional[Callable[..., Tuple[ArrayLike, ArrayLike]]] = None,
    ) -> "Nonlinear":
        """Without arguments: the problem's own nonlinear plant, its file's
        ``[dynamics]`` (formulas whose derivatives are exact; ``Error`` naming
        ``dynamics`` when the problem has none).

        With ``f`` and ``jacobians``: this problem's cost, grid, output map and starts on the continuous plant
        ``dx/dt = f(x, u)`` in place of its ``[plant]`` (which then gives the sizes and,
        typically, the linearisation at the equilibrium). ``jacobians(x, u)`` returns
        ``(df/dx, df/du)``; both take and return float arrays of the absolute state and
        input. The plant is stepped by RK4 in ``substeps`` substeps of the problem's
        step with the input held; the Jacobians are checked against central differences
        at the equilibrium and the first start (``Error`` naming ``jacobians`` when they
        are not f's). Each step calls f and the Jacobians four times per substep from
        Rust (with the GIL), so a run costs about as many Python calls.

        ``hessian(x, u, w, dx, du)``, optional, returns ``(hx, hu)``: the second
        derivatives of f contracted with the weights ``w`` (nx) along the direction
        ``(dx, du)``, that is ``hx = sum_i w_i (d2 f_i/dx dx @ dx + d2 f_i/dx du @ du)``
        and ``hu = sum_i w_i (d2 f_i/du dx @ dx + d2 f_i/du du @ du)``. With it the
        plant has an exact Hessian: ``newton-tr``, :meth:`Nonlinear.certify`,
        :meth:`Nonlinear.hessian_product` and exact DDP run on it (checked against
        central differences of the Jacobians like them, ``Error`` naming ``hessian``)."""
        if f is None and jacobians is None:
            if hessian is not None or substeps != 1:
                raise Error("Problem.nonlinear: hessian, substeps: they go with f and jacobians; a [dynamics] plant has its own in its file")
            return Nonlinear(self, _native.Nonlinear.of_file(self._p))
        if f is None or jacobians is None:
            raise Error("Problem.nonlinear: f, jacobians: expected both, or neither (the file's [dynamics])")

        def f_(x, u):
            return np.asarray(f(x, u), dtype=np.float64).reshape(-1)

        def jac_(x, u):
            a, b = jacobians(x, u)
            a = np.asarray(a, dtype=np.float64)
            b = np.asarray(b, dtype=np.float64)
            return (a.reshape(len(x), -1) if a.ndim < 2 else a, b.reshape(len(x), -1) if b.ndim < 2 else b)

        hess_ = None
        if hessian is not None:
            def hess_(x, u, w, dx, du):
                hx, hu = hessian(x, u, w, dx, du)
                return (
                    np.asarray(hx, dtype=np.float64).reshape(-1),
                    np.asarray(hu, dtype=np.float64).reshape(-1),
                )

        return Nonlinear(self, _native.Nonlinear(self._p, f_, jac_, substeps, hess_))

    def compare(
        self,
        start: int = 0,
        max_iter: int = 5000,
        methods: Optional[Sequence[str]] = None,
        open_loop: Optional[Sequence[str]] = None,
        shooting_coordinates: str = "inputs",
        ddp_hessian: str = "gauss-newton",
    ) -> List[Dict[str, Any]]:
        """Feedback (``methods``, default bfgs and lbfgs, each from zero, lqr and the
        relaxation) against open loop (``open_loop``, default transcription, shooting and
        ddp, each from zero and the relaxation) and DDP's time-varying feedback on one
        start (``trajbench compare --trials 0``): one record per row (kind, method, init, J, iterations, evaluations, seconds,
        termination, certificate: the feedback rows' verdict, else None; rounding: the open-loop rows' relative change
        of J when their inputs and the start move by one rounding unit, else None). The shooting
        runs go over ``shooting_coordinates``: ``inputs``, or ``riccati`` (the Riccati
        coordinates of the LQ part, ``compare --shooting-coordinates riccati``), DDP with
        ``ddp_hessian`` stage Hessians (``gauss-newton`` or ``exact``). Ctrl-C
        stops every run after its current iteration and raises :class:`Interrupted` with
        the rows so far."""
        rows, interrupted = self._p.compare(
            start,
            max_iter,
            None if methods is None else list(methods),
            None if open_loop is None else list(open_loop),
            shooting_coordinates,
            ddp_hessian,
        )
        if interrupted:
            raise Interrupted(rows)
        return rows


@dataclass(frozen=True)
class NonlinearDesign:
    """A static gain designed on a nonlinear plant (:meth:`Nonlinear.synthesize`)."""

    K: np.ndarray
    J: float
    gradient_norm: float
    iterations: int
    termination: str
    seconds: float
    log: Any


class Nonlinear:
    """A problem's cost, grid and starts on a nonlinear plant (:meth:`Problem.nonlinear`):
    J_h, its exact gradient (the discrete adjoint through the integrator's Jacobians),
    closed-loop simulation, static-gain designs (first-order methods and gauss-newton;
    newton-tr too when the plant has second derivatives, ``hessian=``), their
    certificates, Hessian-vector products, transcription, shooting and DDP, as the
    library's ``Problem::nonlinear_feedback``, ``synthesis::certify_nonlinear``,
    ``baseline::transcription_through``, ``baseline::shooting_through`` and
    ``baseline::ddp_through``."""

    def __init__(self, problem: Problem, native: "_native.Nonlinear"):
        self.problem = problem
        self._n = native

    def evaluate(self, K: ArrayLike, start: Optional[int] = None) -> Tuple[float, List[float]]:
        """Mean J_h over the design starts (or start ``start``) and each start's J_h
        (``inf`` where the closed loop diverges)."""
        return self._n.evaluate(self.problem._gain(K), start)

    def cost_and_gradient(self, K: ArrayLike, start: Optional[int] = None) -> Tuple[float, np.ndarray]:
        """J_h and dJ_h/dK (nu, ny)."""
        return self._n.gradient(self.problem._gain(K), start)

    def gradient(self, K: ArrayLike, start: Optional[int] = None) -> np.ndarray:
        return self.cost_and_gradient(K, start)[1]

    def simulate(self, K: ArrayLike, start: int = 0) -> Tuple[np.ndarray, np.ndarray]:
        """The closed loop from design start ``start`` on the plant: states (steps+1, nx)
        and inputs (steps+1, nu)."""
        return self._n.simulate(self.problem._gain(K), start)

    def hessian_product(
        self, K: ArrayLike, V: ArrayLike, start: Optional[int] = None, gauss_newton: bool = False
    ) -> np.ndarray:
        """H V (nu, ny): the Hessian of J_h at K on the plant times the direction V, over
        every entry of K; exact (needs the plant's ``hessian``) or, with
        ``gauss_newton=True``, the Gauss-Newton model's."""
        return self._n.hessian_product(self.problem._gain(K), self.problem._gain(V), start, gauss_newton)[1]

    def certify(
        self,
        K: ArrayLike,
        start: Optional[int] = None,
        gradient_tol: float = 1e-6,
        first_gradient: Optional[float] = None,
    ) -> Dict[str, Any]:
        """What gain K is on the plant, as :meth:`Problem.certify` (gradient, Hessian
        eigenvalues on the non-flat entries, verdict; the flat entries and excited
        directions read off the closed-loop trajectories). ``first_gradient``: a run's
        first gradient norm; the relative gradient is taken against the larger of it
        and |J| / max(1, |K|). Needs the
        plant's second derivatives (``hessian=`` of :meth:`Problem.nonlinear`)."""
        return self._n.certify(self.problem._gain(K), start, gradient_tol, first_gradient)

    def synthesize(
        self,
        method: str = "bfgs",
        init: Union[str, ArrayLike] = "lqr",
        start: Optional[int] = None,
        tol: float = 1e-10,
        rule: str = "rel",
        gradient_tol: float = 0.0,
        max_iter: int = 10_000,
    ) -> NonlinearDesign:
        """A static gain designed on the plant. ``init``: ``"lqr"`` (the problem's LQR
        gain, of its linearisation), ``"zero"`` or an array; ``method``: bb, sd, lbfgs,
        bfgs, lbfgs-inplace, gauss-newton, and newton-tr when the plant has second
        derivatives (``hessian=`` of :meth:`Problem.nonlinear`)."""
        if isinstance(init, str):
            if init == "lqr":
                k0 = self.problem.lqr_gain()
            elif init == "zero":
                k0 = np.zeros(self.problem.gain_shape)
            else:
                raise Error(f"keyword: init: expected lqr, zero or an array, found `{init}`")
        else:
            k0 = self.problem._gain(init)
        r = self._n.synthesize(k0, method, start, tol, rule, gradient_tol, max_iter)
        d = NonlinearDesign(
            r["K"], r["J"], r["gradient_norm"], r["iterations"], r["termination"], r["seconds"], _log_frame(r["log"])
        )
        if r["interrupted"]:
            raise Interrupted(d)
        return d

    def shooting(
        self,
        start: int = 0,
        tol: Optional[float] = None,
        max_iter: int = 20_000,
        solver: str = "lbfgs-inplace",
        coordinates: str = "inputs",
        rule: Optional[str] = None,
    ) -> Dict[str, Any]:
        """Single shooting on the plant from zero inputs at design start ``start``
        (``trajbench openloop --method shooting``): ``solver`` (lbfgs-inplace, lbfgs, sd,
        bb, and newton-tr or gauss-newton in the inputs) over the inputs, or with
        ``coordinates="riccati"`` over the Riccati coordinates of the problem's linear
        plant (its linearisation, typically) closed around this plant, which keeps the
        simulated trajectories near an unstable equilibrium bounded. ``rule`` and ``tol``:
        the stopping rule (``stationary``, ``rel``, ``abs``), by default the command's
        (stationary, 1e-8). A dict of J, inputs (steps+1, nu), states (steps+1, nx),
        iterations, termination."""
        return _raise_if_interrupted(self._n.shooting(start, tol, max_iter, solver, coordinates, rule))

    def transcription(self, start: int = 0, tol: float = 1e-12, max_iter: int = 1000) -> Dict[str, Any]:
        """Direct transcription on the plant from zero inputs at design start ``start``:
        SQP on states and inputs together (the linearised dynamics as the QP's
        constraints, Clarabel; an exact penalty for the steps, so it works on unstable
        plants). A dict of J, inputs (steps+1, nu), states (steps+1, nx; simulated from
        the inputs), iterations, termination, rounding (the relative change of J when the
        inputs and the start move by one rounding unit), max_dynamics_violation."""
        return _raise_if_interrupted(self._n.transcription(start, tol, max_iter))

    def ddp(
        self, start: int = 0, tol: Optional[float] = None, max_iter: int = 20_000, hessian: str = "gauss-newton"
    ) -> Dict[str, Any]:
        """DDP on the plant from zero inputs at design start ``start``: iLQR
        (``hessian="gauss-newton"``) or DDP proper (``"exact"``: the plant's second
        derivatives too, whose gains at the optimum are the optimal inputs' sensitivity
        to the state). A dict of J, inputs (steps+1, nu), states (steps+1, nx), gains
        (steps+1, nu, nx; the law u_k = inputs[k] - gains[k] (x_k - states[k])),
        iterations, termination."""
        if tol is None:
            return _raise_if_interrupted(self._n.ddp(start, max_iter=max_iter, hessian=hessian))
        return _raise_if_interrupted(self._n.ddp(start, tol, max_iter, hessian))


def _raise_if_interrupted(r: Dict[str, Any]) -> Dict[str, Any]:
    """A run's dict, or :class:`Interrupted` with it when Ctrl-C stopped the run."""
    if r.pop("interrupted"):
        raise Interrupted(r)
    return r


def sweep(
    problem: Problem,
    methods: Sequence[str] = ("bb", "sd", "lbfgs", "bfgs"),
    tol: Optional[float] = None,
    rule: Optional[str] = None,
    max_iter: Optional[int] = None,
    jobs: int = 1,
    scale: Optional[str] = None,
) -> List[Dict[str, Any]]:
    """One design per design start and method (``trajbench sweep``), on ``jobs``
    threads (0: one per core): one record per design, in (start, method) order. Ctrl-C
    stops the designs in progress after their current iteration, starts no other, and
    raises :class:`Interrupted` with the records of the designs begun. ``scale``:
    ``"linear"`` or ``"log"`` (see :meth:`Problem.synthesize`)."""
    records, interrupted = problem._p.sweep(list(methods), tol, rule, max_iter, scale, jobs)
    if interrupted:
        raise Interrupted(records)
    return records


_KEYWORDS = {
    "plant.a": "A",
    "plant.b": "B",
    "plant.ad": "Ad",
    "plant.bd": "Bd",
    "plant.c": "C",
    "plant.x_e": "x_e",
    "plant.u_e": "u_e",
    "cost.state": "Q",
    "cost.input": "R",
    "cost.cross": "N",
    "cost.terminal": "S",
    "time.horizon": "horizon",
    "time.step": "step",
    "synthesis.mask": "mask",
    "synthesis.tolerance": "tol",
    "synthesis.max_iter": "max_iter",
}


def _keyword_names(message: str) -> str:
    """``Problem.lti: cost.state: ...`` -> ``Problem.lti: Q (cost.state): ...``."""
    prefix = "Problem.lti: "
    if not message.startswith(prefix):
        return message
    rest = message[len(prefix):]
    for key, kw in sorted(_KEYWORDS.items(), key=lambda kv: -len(kv[0])):
        if rest.startswith(key):
            return f"{prefix}{kw} ({key}){rest[len(key):]}"
    return message
