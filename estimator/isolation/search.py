"""The joint-torque hypothesis search (paper Sec. IV-B, several contacts; Sec. VI's rank deficit).

A hypothesis is a set of bodies, one 6D wrench each (force, moment about the world origin);
its stacked world Jacobians J_C give tau = J_C^T W in the least-squares sense, and
RD = 6 Nc - rank(J_C) says whether the wrenches are unique. The search starts from the loaded
end effectors and the leaves of the active set and adds one body at a time while generalized
force rows stay over threshold. Each option is screened cheaply (Frisch-Waugh-Lovell: the new
body's wrench from the part of its Jacobian the others do not explain). Residuals are compared
on the data's own scale (twice the smallest residual, or rounding: eps cond(J) |tau|), not with
fixed constants: every other body that explains tau as well is a rival, and the contact is then
reported as a best guess with the rivals named, never as isolated. The search makes at most
``SEARCH_BUDGET`` fits (``Estimate.truncated``).

The reported RD is that of the data's explanation space: the chosen set's own where it is
unique, else the largest RD of the chosen set plus one body that another explanation brings in
(``explanation_deficit``). With exact data a set that explains tau only up to a residual that
one more contact explains exactly is not the explanation, though every residual row is below
its threshold (``_hidden_contacts``): nothing of it is reported isolated.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..types import ContactEstimate
from ..weighting import CHI2_MARGIN
from .identification import wrench_about
from .linalg import GRAM_MIN_TOL, determined_blocks, lstsq_rank, solve_normal

EPS = float(np.finfo(float).eps)
_ROUNDING_RANK = 1e-12  # singular values below this fraction of the largest are rounding

# a hypothesis explains the data "as well" as the best one when its residual is within this
# factor of the best residual (the data's own scale: with noise, the noise the best fit leaves)
AS_WELL = 2.0
# margin over eps cond(A) |tau| of the residual that rounding alone leaves
ROUNDING_MARGIN = 1e3
NO_FORCE = 1e-18  # [N^2] |f|^2 below this: no force, so no line of action

# hypothesis fits one joint-torque search may make (a permanent alarm on noise would otherwise
# try every body every sample); the estimate says when the search hit it (Estimate.truncated)
SEARCH_BUDGET = 64


# sum_k |J_k^T w_k| / |tau| above this: contact wrenches balancing each other out of the data
MAX_AMPLIFICATION = 100.0


@dataclass(kw_only=True)
class _Fit:
    """The least-squares fit of one contact hypothesis: tau_rows ~ A w, one 6D wrench per body.

    Attributes:
        w: (6 Nc,) wrenches (force, moment about the world origin), world axes.
        rank: numerical rank of A (``rank_tolerance``).
        vt, s: right singular vectors (rows) and singular values, largest first; None when the
            rank was certified full without them.
        resid: tau_rows - A w.
        over: residual rows over their detection threshold.
        deficit: RD = 6 Nc - rank.
        lever: sum over the free bodies of |f . m| / |f|^2 [m]: the moment along the line of
            action per unit force (0 for a single pushing force).
        resid_norm: |resid| [N, N m].
        tau_norm: |tau_rows|.
        gram, atb: the normal equations A^T A, A^T tau_rows (None when the SVD of A decided).
    """

    w: np.ndarray
    rank: int
    vt: np.ndarray | None
    s: np.ndarray | None
    resid: np.ndarray
    over: int
    deficit: int
    lever: float
    worst_lever: float
    resid_norm: float
    tau_norm: float
    gram: np.ndarray | None = None
    atb: np.ndarray | None = None
    resid_norm_all: float = math.nan  # the residual with every rank above rounding kept
    cond: float = 1.0  # cond(A) at the rank kept (the screening fits)
    redundancy: int = 1  # rows the bodies move minus the rank: 0 = saturated, fits anything
    over_all: int = 0  # rows over threshold with every rank above rounding kept

    def numerical_floor(self) -> float:
        """Residual norm that rounding alone can leave [N, N m]: a residual below it is zero.

        The screening fits come from SVDs (backward stable): their residual is exact to about
        eps cond(A) |tau|, with a margin of 1e3 for the accumulation over the rows.
        """
        return ROUNDING_MARGIN * EPS * self.cond * self.tau_norm

    def rounding_floor(self) -> float:
        """The residual rounding alone can leave in a fit of ``_fit``: eps cond(A) |tau| with
        ``ROUNDING_MARGIN`` (cond from the singular values, else the bound tr(G) tr(G^+))."""
        if self.gram is not None:
            cond = math.sqrt(float(np.trace(self.gram) * np.trace(np.linalg.pinv(self.gram))))
        elif self.s is not None and self.rank:
            cond = float(self.s[0] / self.s[self.rank - 1])
        else:
            cond = 1.0
        return ROUNDING_MARGIN * EPS * cond * self.tau_norm

    def keeps_residual_of(self, other: _Fit) -> bool:
        """Whether this fit leaves no more residual than ``other`` on the data's scale (twice
        its residual, or rounding; for the fits of ``_fit``)."""
        return self.resid_norm <= AS_WELL * other.resid_norm + self.rounding_floor()

    def explains_like(self, best: _Fit) -> bool:
        """Whether this hypothesis explains the data as well as ``best`` does: its residual
        (every rank above rounding kept) within twice the best one's, or within rounding."""
        return self.resid_norm_all <= AS_WELL * best.resid_norm_all + best.numerical_floor()


@dataclass(kw_only=True)
class _Search:
    fit: _Fit
    cands: list
    rivals: dict  # added body joint -> [(rival body joint, its entry point (3,))]
    truncated: bool


@dataclass(kw_only=True)
class PathResult:
    """What one isolation path concludes: contacts, RD, ambiguity, the reasons, truncation.

    ``rank_deficit`` is the RD of the data's explanation space (``explanation_deficit``).
    """

    contacts: list[ContactEstimate]
    rank_deficit: int = 0
    ambiguous: bool = False
    message: str = ""
    truncated: bool = False


@dataclass(kw_only=True)
class Candidate:
    joint: int
    kind: str  # "free" or "end_effector"
    link: str
    point_link: np.ndarray | None = None  # end effectors: point in the link frame


class HypothesisSearch:
    """Contact hypotheses from generalized forces (a mixin of ``Isolator``)."""

    # (nv,) each row's noise [N, N m] for ``_deepen``'s chi-square rule (the rows of tau as
    # given: ones when the rows are weighted already); None = off (``deepen_chi2``)
    deepen_sigma: np.ndarray | None = None

    def joint_torque_path(
        self,
        tau: np.ndarray,
        rows: np.ndarray,
        joints,
        allowed_links: set[str] | None,
        segment_of: str,
        skip_segments: set[str] = frozenset(),
        root_joint: int = 1,
        method: str = "jt",
    ) -> PathResult:
        """Isolate contacts from generalized forces (rows of tau that only those contacts make).

        The hypothesis search (``_search``) settles on a set of bodies; then, per body: a known
        end effector keeps its full wrench at its point; a free body's wrench W = (f, m_O) is
        isolated on its line of action (``isolate_line``) when its block is determined (not in
        the null space), it has no rival, it is a single pushing force and the wrenches do not
        cancel beyond ``MAX_AMPLIFICATION``; otherwise it becomes a best guess (``_guess``).
        With every contact isolated, ``identify`` re-solves the wrenches at the points.

        Returns:
            PathResult: contacts, RD of the explanation space, ambiguity, reasons, truncation.
        """
        cfg = self.config
        if not isinstance(joints, frozenset):
            joints = frozenset(joints)
        active = self.active_joints(tau, joints)
        base_on = self.base_active(tau)
        if not active and not base_on:
            return PathResult(contacts=[])
        cands: list[Candidate] = []
        for c in self.known:
            if self.robot.link_segment[c.link] in skip_segments:
                continue
            # an end effector is loaded when any joint of its chain (or beyond it) is active;
            # its own last joint may well be quiet (a foot's ankle roll while standing)
            chain = self.robot.chains[self.robot.joint_chain[c.joint]]
            if (
                any(j in active for j in self.subtree[c.joint])
                or any(j in active for j in chain)
                or (c.joint == root_joint and base_on)
            ):
                cands.append(c)
        self._add_leaves(cands, active, allowed_links)
        if not cands and base_on:
            cands.append(
                Candidate(
                    joint=root_joint, kind="free", link=self.robot.joint_first_link(root_joint)
                )
            )
        if not cands:
            # active joints with nothing allowed beyond them (e.g. a waist joint between
            # sensors whose own links have no collision geometry): detected, not isolable
            leaf = self.leaves(active)[0]
            names = ", ".join(self.robot.model.names[j] for j in sorted(active))
            body = Candidate(joint=leaf, kind="free", link=self.robot.joint_first_link(leaf))
            msg = (
                f"joints {names} over threshold, but no body with collision geometry that "
                "could explain them lies beyond them (contact on a part without geometry, or "
                "a model error)"
            )
            return PathResult(
                contacts=[self.unisolated(body, np.full(6, np.nan), method, segment_of)],
                ambiguous=True,
                message=msg,
            )
        search = self._search(cands, active, tau, rows, joints, allowed_links)
        fit, cands = search.fit, search.cands
        w, rank, vt, s = fit.w, fit.rank, fit.vt, fit.s
        nc = len(cands)
        determined = determined_blocks(vt, s, rank, nc)
        contacts: list[ContactEstimate] = []
        ambiguous = fit.deficit > 0
        messages = []
        # the bodies that other explanations of the data add to the chosen set (rivals,
        # hidden contacts, second contacts): see ``explanation_deficit``
        others = [b for found in search.rivals.values() for b, _, _ in found]
        if search.truncated:
            ambiguous = True
            messages.append(
                f"hypothesis search stopped at its budget of {SEARCH_BUDGET} fits "
                "(the answer may be incomplete)"
            )
        if fit.over > 0:
            ambiguous = True
            messages.append(
                f"{fit.over} generalized-force rows stay over threshold after "
                f"{nc} contacts (another contact, or a model error)"
            )
        taken = {x.joint for x in cands}
        amplification = self._amplification(cands, fit, rows)
        if amplification > MAX_AMPLIFICATION:
            ambiguous = True
            messages.append(
                f"the contact wrenches cancel each other: their generalized forces add up to "
                f"{amplification:.3g} times |tau_ext| (more than {MAX_AMPLIFICATION:g}), "
                "so the data cannot support them; forces are not reliable"
            )
        for k, c in enumerate(cands):
            wk = w[6 * k : 6 * k + 6]
            if c.kind == "end_effector":
                p = self.link_point_world(c.link, c.point_link)
                contacts.append(
                    ContactEstimate(
                        link=c.link,
                        point_world=p,
                        wrench_world=wrench_about(wk, p),
                        method=method,
                        kind="end_effector",
                        isolated=bool(determined[k]) and amplification <= MAX_AMPLIFICATION,
                        segment=segment_of,
                        body_joint=c.joint,
                    )
                )
                continue
            fk, mk = wk[:3], wk[3:]
            fn2 = float(fk @ fk)
            reason = ""
            rivals = search.rivals.get(c.joint, ())
            if not determined[k]:
                pass  # (the rank deficit message below says it)
            elif rivals:
                names = ", ".join(self.robot.joint_first_link(b) for b, _, _ in rivals)
                reason = (
                    f"contact near body {c.link} is not unique: a pushing force on "
                    f"{names} explains the joint torques as well"
                )
            elif fn2 <= NO_FORCE or abs(float(fk @ mk)) / fn2 > cfg.max_pure_moment_lever:
                reason = (
                    f"wrench on body {self.robot.joint_first_link(c.joint)} is not a single "
                    "pushing force (moment along its line of action)"
                )
            elif amplification > MAX_AMPLIFICATION:
                reason = "(said above)"
            following = self.pieces_following(c.joint, active, taken, allowed_links)
            point, piece, x0, d, pure = self.isolate_line(
                wk,
                following,
                accept=lambda b, c=c, wk=wk: self.quiet_consistent(c.joint, b, wk, tau),
            )
            if point is None and not reason and determined[k]:
                reason = (
                    f"line of action from body {self.robot.joint_first_link(c.joint)} "
                    "meets no collision surface"
                )
            if reason or not determined[k]:
                ambiguous = True
                if reason.startswith("wrench on body"):
                    # a moment along the line of action needs a second contact: on a body
                    # the line continues into, or on this body itself (two equal blocks)
                    after = {self.pieces[i].joint_id for i in following} - {c.joint}
                    others.extend(sorted(after) or [c.joint])
                if reason and reason != "(said above)":
                    messages.append(reason)
                deepest = max(rivals, key=lambda r: len(self._ancestors(r[0])), default=None)
                if deepest is not None and len(self._ancestors(deepest[0])) > len(
                    self._ancestors(c.joint)
                ):
                    # the rival furthest out along the tree is the best guess (the paper's
                    # last body over threshold); the hypothesis the search chose is a rival
                    b, point, wb = deepest
                    rivals = [r for r in rivals if r[0] != b]
                    rivals.append((c.joint, point, wk))
                    c = Candidate(joint=b, kind="free", link=self.robot.joint_first_link(b))
                    wk = wb
                    following = self.pieces_following(b, active, taken, allowed_links)
                    point, piece, x0, d, pure = self.isolate_line(wk, following)
                contacts.append(
                    self.guess_contact(
                        c, wk, method, segment_of, point, piece, x0, d, following, rivals
                    )
                )
                continue
            contacts.append(
                ContactEstimate(
                    link=self.pieces[piece].link,
                    point_world=point,
                    wrench_world=wrench_about(wk, point),
                    method=method,
                    kind="collision",
                    isolated=True,
                    segment=segment_of,
                    body_joint=self.pieces[piece].joint_id,
                    line_point_world=x0,
                    line_direction_world=d,
                    pure_moment=pure,
                )
            )
        if fit.deficit > 0:
            messages.append(f"rank deficit {fit.deficit}: contact wrenches not unique")
        if not ambiguous and any(c.kind == "collision" for c in contacts):
            # (known end-effector wrenches alone: the fit above already is the identification)
            self.identify(contacts, tau, rows, fit, cands)
        hidden = []
        if not search.truncated and any(c.isolated for c in contacts):
            hidden = self._hidden_contacts(
                contacts, rows, tau, joints, allowed_links, root_joint, fit, cands
            )
        if hidden:
            # what the contacts leave, one more contact explains: nothing is determined
            ambiguous = True
            others.extend(hidden)
            names = ", ".join(self.robot.joint_first_link(b) for b in hidden)
            messages.append(
                "the contacts leave a residual in the joint torques (below the detection "
                f"thresholds) that one more contact on {names} explains exactly: the wrenches "
                "depend on it and are not determined"
            )
            for c in contacts:
                if c.isolated and c.kind == "collision":
                    c.kind, c.guess, c.spread = "unisolated", True, math.nan
                c.isolated = False
        rank_deficit = fit.deficit
        if ambiguous:
            rank_deficit = self.explanation_deficit(fit.deficit, cands, others, rows)
        return PathResult(
            contacts=contacts,
            rank_deficit=rank_deficit,
            ambiguous=ambiguous,
            message="; ".join(messages),
            truncated=search.truncated,
        )

    def _search(self, cands, active, tau, rows, joints, allowed_links) -> _Search:
        """The joint-torque hypothesis search (paper Sec. IV-B, several contacts).

        Start from the loaded end effectors and the leaves of the active set; while rows stay
        over threshold, add the one body (a leaf of what is left, or a body on the path to the
        others) whose fit explains tau best: fewest rows over threshold, full rank, a single
        pushing force on every free body, then the smallest residual. Every other body whose
        pushing force explains the data as well (``_Fit.explains_like``: the data's own scale)
        and whose line of action meets its surface is a rival: the added contact is then not
        unique. The search stops after ``SEARCH_BUDGET`` fits (``truncated``).
        """
        cfg = self.config
        tau_rows = tau[rows]
        thr_rows = self.row_threshold[rows]
        jac: dict[int, np.ndarray] = {}
        fit = self.fit_set(cands, rows, tau_rows, thr_rows, jac)
        n_fits = 1
        truncated = False
        rivals: dict[int, list[tuple[int, np.ndarray]]] = {}
        lever_max = cfg.max_pure_moment_lever

        def key(f: _Fit):
            # a rank-deficient fit's wrenches are not unique (some may be pushing forces); a
            # full-rank fit that needs a moment along a line of action explains nothing
            return (f.deficit == 0 and f.worst_lever > lever_max, f.deficit > 0, f.resid_norm)

        for _ in range(cfg.max_contacts - len(cands)):
            if fit.over == 0:
                break
            # one more contact: on a leaf of what is left, or on a body the others hide
            resid_full = np.zeros_like(tau)
            resid_full[rows] = fit.resid
            have = {c.joint for c in cands}
            options = set(self.leaves(self.active_joints(resid_full, joints)))
            for j in list(have) + list(options):
                options.update(self._ancestors(j))
            options = sorted(b for b in options - have if self._body_allowed(b, allowed_links))
            if n_fits + len(options) > SEARCH_BUDGET:
                truncated = True
                options = options[: max(0, SEARCH_BUDGET - n_fits)]
            if not options:
                break
            fits = self._extensions(cands, options, rows, tau_rows, thr_rows, jac)
            n_fits += len(options)
            trials = [
                (f, [*cands, Candidate(joint=b, kind="free", link=self.robot.joint_first_link(b))])
                for f, b in zip(fits, options, strict=True)
            ]
            # the data's own scale: the smallest residual any trial leaves; the trials that
            # explain the data as well as that one compete, and among them the full-rank
            # single pushing forces come first
            # (a saturated fit, as many unknowns as the rows its bodies move, explains any data
            # exactly: its zero residual says nothing about the data's scale)
            # an explanation leaves no row over threshold (with every rank kept); among them
            # the residuals compare on the data's own scale
            within = [t for t in trials if t[0].over_all == 0]
            informative = [t for t in within if t[0].redundancy > 0] or within or trials
            tightest = min(informative, key=lambda t: t[0].resid_norm_all)[0]
            explaining = [
                t
                for t in trials
                if (t[0].over_all == 0 or t[0] is tightest) and t[0].explains_like(tightest)
            ]
            best, best_cands = min(explaining, key=lambda t: key(t[0]))
            if best.over >= fit.over:
                break
            # (the screening fit decided the order; the chosen set gets its own fit)
            fit, cands = self.fit_set(best_cands, rows, tau_rows, thr_rows, jac), best_cands
            added = cands[-1].joint
            found = []
            for f, t in explaining:
                b = t[-1].joint
                if b == added:
                    continue
                if f.deficit > 0:
                    # its wrenches are not unique: some of them may well be pushing forces
                    found.append((b, None, f.w[-6:]))
                    continue
                if f.worst_lever > lever_max:
                    continue
                wb = f.w[-6:]
                following = self.pieces_following(b, active, have, allowed_links)
                point = self.isolate_line(
                    wb,
                    following,
                    accept=lambda x, b=b, wb=wb: self.quiet_consistent(b, x, wb, tau),
                )[0]
                if point is not None:
                    found.append((b, point, wb))
            if found:
                rivals[added] = found
            if truncated:
                break
        if not truncated:
            fit, cands, moved = self._deepen(cands, fit, active, rows, tau_rows, thr_rows, jac)
            for child, parent, w_parent in moved:
                rivals.setdefault(child, []).append((parent, None, w_parent))
        rivals = self._confirm_rivals(rivals, cands, fit, rows, tau_rows, thr_rows, jac)
        return _Search(fit=fit, cands=cands, rivals=rivals, truncated=truncated)

    def _confirm_rivals(self, rivals, cands, fit, rows, tau_rows, thr_rows, jac) -> dict:
        """Keep the rivals that still explain the data as well once the set is complete.

        A rival was found when its body was added, against the set of that moment; the bodies
        added or moved later may explain the rest exactly. Each rival then replaces its body in
        the final set, and stays a rival only if that fit leaves no more residual than the
        final one (on the data's scale) with a single pushing force where it has full rank.
        """
        joints = [c.joint for c in cands]
        moved = np.zeros(len(rows), dtype=bool)
        for j in joints:
            moved |= self.support_rows(j, rows)
        # a saturated final set (as many unknowns as the rows it moves) fits anything: its
        # residual is no scale, and a rival then only has to leave no row over threshold
        saturated = int(np.count_nonzero(moved)) <= fit.rank
        out = {}
        for added, found in rivals.items():
            if added not in joints:
                continue
            k = joints.index(added)
            kept = []
            for b, point, _ in found:
                trial = list(cands)
                trial[k] = Candidate(joint=b, kind="free", link=self.robot.joint_first_link(b))
                f = self.fit_set(trial, rows, tau_rows, thr_rows, jac)
                if f.deficit == 0:
                    if f.over > 0 or f.worst_lever > self.config.max_pure_moment_lever:
                        continue
                    resid = f.resid
                else:  # (its wrenches are not unique: every rank above rounding kept)
                    a = np.concatenate([jac[c.joint][:, rows] for c in trial]).T
                    x = np.linalg.lstsq(a, tau_rows, rcond=_ROUNDING_RANK)[0]
                    resid = tau_rows - a @ x
                if np.any(np.abs(resid) > thr_rows):
                    continue
                if not saturated and math.sqrt(resid @ resid) > AS_WELL * fit.resid_norm + (
                    f.rounding_floor()
                ):
                    continue
                kept.append((b, point if f.deficit == 0 else None, f.w[6 * k : 6 * k + 6]))
            if kept:
                out[added] = kept
        return out

    def _extensions(self, cands, options, rows, tau_rows, thr_rows, jac) -> list[_Fit]:
        """The fits of ``cands`` plus each one of the ``options`` bodies, all at once.

        Frisch-Waugh-Lovell: with A0 the stacked Jacobians of ``cands`` and B a new body's,
        the new body's wrench of the joint least-squares fit is w_b = (P B)^+ P tau, where P
        projects onto the complement of range(A0); the residual is P tau - P B w_b, the others'
        wrenches A0^+ (tau - B w_b), and rank [A0 B] = rank A0 + rank P B. One SVD of A0, then
        one batched SVD of the (rows, 6) blocks P B. Singular values count against the largest
        of A0 (or of B when that is larger), as ``rank_tolerance`` says.
        """
        tol = self.config.rank_tolerance
        for j in [c.joint for c in cands] + list(options):
            if j not in jac:
                jac[j] = self.jacobian_world(j)
        a0 = np.concatenate([jac[c.joint][:, rows] for c in cands]).T
        u, s, vt = np.linalg.svd(a0, full_matrices=False)
        r0 = int(np.count_nonzero(s > tol * s[0])) if s.size else 0
        q0 = u[:, :r0]
        pinv0 = (vt[:r0].T / s[:r0]) @ q0.T
        resid0 = tau_rows - q0 @ (q0.T @ tau_rows)
        bs = np.stack([jac[b][:, rows].T for b in options])  # (k, m, 6)
        pb = bs - q0 @ (q0.T @ bs)
        ub, sb, vbt = np.linalg.svd(pb, full_matrices=False)
        top = np.maximum(s[0] if s.size else 0.0, np.sqrt((bs * bs).sum(axis=(1, 2))))
        keep = sb > tol * top[:, None]  # (k, 6)
        coef = np.einsum("kmi,m->ki", ub, resid0) * keep
        w_b = np.einsum("kij,ki->kj", vbt, np.divide(coef, sb, out=np.zeros_like(sb), where=keep))
        resid = resid0 - np.einsum("kmi,ki->km", ub, coef)
        w0 = (tau_rows - np.einsum("kmi,ki->km", bs, w_b)) @ pinv0.T
        ranks = keep.sum(axis=1)
        # rows each hypothesis can move at all (the union of its bodies' supports)
        moved0 = np.zeros(len(rows), dtype=bool)
        for c in cands:
            moved0 |= self.support_rows(c.joint, rows)
        touched = [int(np.count_nonzero(moved0 | self.support_rows(b, rows))) for b in options]
        n0 = a0.shape[1]
        # how well each hypothesis can explain tau at all: every singular value above rounding
        # kept (differs from the residual above only where rank_tolerance dropped some)
        resid_all = np.sqrt((resid * resid).sum(axis=1))
        over_all = np.count_nonzero(np.abs(resid) > thr_rows, axis=1)
        r0_all = int(np.count_nonzero(s > _ROUNDING_RANK * s[0])) if s.size else 0
        dropped = (sb > _ROUNDING_RANK * top[:, None]).sum(axis=1) > ranks
        for k in np.flatnonzero(dropped | (r0_all > r0)).tolist():
            stacked = np.concatenate([a0, bs[k]], axis=1)
            x = np.linalg.lstsq(stacked, tau_rows, rcond=_ROUNDING_RANK)[0]
            r = tau_rows - stacked @ x
            resid_all[k] = math.sqrt(r @ r)
            over_all[k] = np.count_nonzero(np.abs(r) > thr_rows)
        tau_norm = math.sqrt(tau_rows @ tau_rows)
        s_low = s[r0 - 1] if r0 else 1.0
        out = []
        for k, b in enumerate(options):
            w = np.concatenate([w0[k], w_b[k]])
            trial = [*cands, Candidate(joint=b, kind="free", link="")]
            lever, worst = self._levers(trial, w)
            rb = int(ranks[k])
            low = min(s_low, sb[k, rb - 1]) if rb else s_low
            out.append(
                _Fit(
                    w=w,
                    rank=r0 + rb,
                    vt=None,
                    s=None,
                    resid=resid[k],
                    over=int(np.count_nonzero(np.abs(resid[k]) > thr_rows)),
                    deficit=n0 + 6 - r0 - rb,
                    lever=lever,
                    worst_lever=worst,
                    resid_norm=float(np.sqrt(resid[k] @ resid[k])),
                    resid_norm_all=float(resid_all[k]),
                    over_all=int(over_all[k]),
                    redundancy=touched[k] - (r0 + rb),
                    tau_norm=tau_norm,
                    cond=float(top[k] / low) if low > 0 else math.inf,
                )
            )
        return out

    @staticmethod
    def _levers(cands, w) -> tuple[float, float]:
        """Sum and largest over the free bodies of |f . m| / |f|^2 [m] (inf for no force)."""
        lever = worst = 0.0
        for k, c in enumerate(cands):
            if c.kind != "free":
                continue
            f, m = w[6 * k : 6 * k + 3], w[6 * k + 3 : 6 * k + 6]
            fn2 = float(f @ f)
            one = abs(float(f @ m)) / fn2 if fn2 > NO_FORCE else math.inf
            lever += one
            worst = max(worst, one)
        return lever, worst

    def _amplification(self, cands, fit: _Fit, rows) -> float:
        """sum_k |A_k w_k| / |tau_rows|: how much the contacts' generalized forces cancel.

        1 for one contact; a few for contacts that oppose each other (a squeeze); far above
        that only when the fit balances huge wrenches against each other along an
        ill-conditioned direction, which the data's scale cannot support.
        """
        if len(cands) < 2 or fit.tau_norm == 0.0:
            return 1.0
        total = 0.0
        for k, c in enumerate(cands):
            part = self.jacobian_world(c.joint)[:, rows].T @ fit.w[6 * k : 6 * k + 6]
            total += math.sqrt(part @ part)
        return total / fit.tau_norm

    def guess_contact(self, c, wk, method, segment, point, piece, x0, d, following, rivals):
        """A best guess for a contact the data does not isolate (contract: guess=True,
        isolated=False): the entry point of the least-squares (minimum-norm) wrench's line of
        action into the body or the bodies following it, or when the line misses them, the
        point of their bounding spheres nearest to the line. ``spread`` is the largest distance
        from the guess to a rival's point, or to the far side of the bodies' bounding spheres
        when the wrench itself is not unique."""
        est = self.unisolated(c, wk, method, segment)
        est.line_point_world, est.line_direction_world = x0, d
        if point is None:
            point = self.nearest_point(x0, d, following)
        if point is None:
            return est
        est.point_world = np.asarray(point, dtype=float)
        est.wrench_world = wrench_about(wk, est.point_world)
        est.guess = True
        est.alternatives = tuple(self.robot.joint_first_link(b) for b, _, _ in rivals)
        points = [p for _, p, _ in rivals if p is not None]
        if points and len(points) == len(rivals):
            est.spread = max(float(np.linalg.norm(p - est.point_world)) for p in points)
        elif following:
            est.spread = self.pieces_extent(est.point_world, following)
        if piece >= 0:
            est.link = self.pieces[piece].link
            est.body_joint = self.pieces[piece].joint_id
        return est

    def fit_set(self, cands, rows, tau_rows, thr_rows, jac) -> _Fit:
        """The least-squares fit of one wrench per candidate of ``cands`` to the residual rows
        ``rows`` (values ``tau_rows``, thresholds ``thr_rows``); ``jac`` caches world Jacobians
        by joint (pass {} for a fresh cache)."""
        blocks = []
        for c in cands:
            if c.joint not in jac:
                jac[c.joint] = self.jacobian_world(c.joint)
            blocks.append(jac[c.joint][:, rows])
        a = (np.concatenate(blocks) if len(blocks) > 1 else blocks[0]).T
        tol = self.config.rank_tolerance
        gram = atb = None
        if tol >= GRAM_MIN_TOL:
            gram, atb = a.T @ a, a.T @ tau_rows
            w, rank, vt, s = solve_normal(gram, atb, tol)
        else:
            w, rank, vt, s = lstsq_rank(a, tau_rows, tol)
        resid = tau_rows - a @ w
        over = int(np.count_nonzero(np.abs(resid) > thr_rows))
        lever, worst = self._levers(cands, w)
        return _Fit(
            w=w,
            rank=rank,
            vt=vt,
            s=s,
            resid=resid,
            over=over,
            deficit=6 * len(cands) - rank,
            lever=lever,
            worst_lever=worst,
            resid_norm=math.sqrt(resid @ resid),
            tau_norm=math.sqrt(tau_rows @ tau_rows),
            gram=gram,
            atb=atb,
        )

    def rank_deficit(self, q: np.ndarray, joints, rows: np.ndarray | None = None) -> int:
        """RD = 6 Nc - rank(J) of wrenches on the given bodies (stacked world Jacobians)."""
        self.update_kinematics(q)
        rows = self.all_rows if rows is None else rows
        joints = list(joints)
        if not joints:
            return 0
        a = np.vstack([self.jacobian_world(j)[:, rows] for j in joints]).T
        _, rank, _, _ = lstsq_rank(a, np.zeros(a.shape[0]), self.config.rank_tolerance)
        return 6 * len(joints) - rank

    def explanation_deficit(self, deficit: int, cands, others, rows) -> int:
        """The rank deficit of the data's explanation space: max over b of RD(C + b).

        C is the chosen set, each b a body that another explanation of the data brings in:
        a rival that replaces one of C's bodies, a hidden contact that joins them, a second
        contact that a moment along a line of action needs (on a body the line continues into,
        or on the same body: two equal blocks). The set C + b carries both explanations,
        which differ by a null vector of its stacked Jacobian, so RD(C + b) >= 1 whenever
        they really differ: an ambiguous estimate never reports RD = 0 because each rival set
        happened to have full rank. The largest of these RDs is reported; with no other
        explanation it is the chosen set's own RD = 6 Nc - rank(J_C) (``deficit``). The ranks
        are the search's (``rank_tolerance``, against the largest singular value, as in
        ``_extensions``).
        """
        if not others:
            return deficit
        tol = self.config.rank_tolerance
        a0 = np.concatenate([self.jacobian_world(c.joint)[:, rows] for c in cands]).T
        u, s, _ = np.linalg.svd(a0, full_matrices=False)
        q0 = u[:, : int(np.count_nonzero(s > tol * s[0]))]
        # rank [J_C; J_b] = rank J_C + rank of the part of J_b that J_C does not span
        bs = np.stack([self.jacobian_world(b)[:, rows].T for b in sorted(set(others))])
        pb = bs - q0 @ (q0.T @ bs)
        if tol >= GRAM_MIN_TOL:  # (k, 6, 6) Gram matrices resolve these ratios (``linalg``)
            sb = np.sqrt(np.maximum(np.linalg.eigvalsh(np.swapaxes(pb, 1, 2) @ pb), 0.0))
        else:
            sb = np.linalg.svd(pb, compute_uv=False)
        top = np.maximum(s[0], np.sqrt((bs * bs).sum(axis=(1, 2))))
        added = np.count_nonzero(sb > tol * top[:, None], axis=1)
        return max(deficit, 6 * (len(cands) + 1) - q0.shape[1] - int(added.min()))

    def _hidden_contacts(
        self, contacts, rows, tau, joints, allowed_links, root_joint, fit=None, fit_cands=()
    ):
        """Bodies whose one more contact explains exactly what the contacts leave.

        With exact data (``rank_tolerance`` below ``GRAM_MIN_TOL``, the ideal analysis) a set
        of contacts that explains tau only to a residual above rounding is not the
        explanation, even when every residual row is below its detection threshold: a contact
        whose own signature is that small (a force on the body next to a known end effector,
        nearly through the joint axis between them) still moves the others' wrenches
        arbitrarily far. The contacts are fitted on the bodies they were isolated on (one 6D
        wrench each); if that leaves more than rounding, each allowed body outside them is
        tried as one more contact (``_extensions``), and those that leave only rounding (and
        do not saturate the rows they move) are returned. With noisy data no residual is
        exact, so this test is not made. ``fit`` (of ``fit_cands``) is reused when the
        contacts lie on its bodies.
        """
        if self.config.rank_tolerance >= GRAM_MIN_TOL or not contacts:
            return []
        cands = [Candidate(joint=c.body_joint, kind="free", link=c.link) for c in contacts]
        tau_rows, thr_rows = tau[rows], self.row_threshold[rows]
        if fit is None or [c.joint for c in cands] != [c.joint for c in fit_cands]:
            fit = self.fit_set(cands, rows, tau_rows, thr_rows, {})
        if fit.over > 0 or fit.resid_norm <= fit.rounding_floor():
            return []
        taken = {c.joint for c in cands}
        options = sorted(
            b
            for b in {*joints, root_joint} - taken
            if b > 0 and self._body_allowed(b, allowed_links)
        )
        if not options:
            return []
        fits = self._extensions(cands, options, rows, tau_rows, thr_rows, {})
        return [
            b
            for f, b in zip(fits, options, strict=True)
            if f.redundancy > 0
            and f.resid_norm_all <= f.numerical_floor()
            and fit.resid_norm > AS_WELL * f.resid_norm_all + fit.rounding_floor()
        ]

    def _deepen(self, cands, fit, active, rows, tau_rows, thr_rows, jac):
        """Move free candidates into quiet child bodies while that lowers the rank deficit or
        explains a residual the parent cannot (the paper's correction along the following links).

        A contact beyond a joint whose torque happened to stay below threshold is first
        hypothesised on the parent body; there the stacked Jacobian can be rank deficient
        although the true contact set is not. The child body explains the same data (its quiet
        joint row then takes part in the fit) and may remove the deficit. Where the parent
        explained the data as well as the child does, both are explanations: the parent is
        returned as the child's rival (``moved``).

        With ``deepen_sigma`` (``EstimatorConfig.deepen_chi2``) the child is also better when
        its chi-square (the weighted least-squares residual in units of each row's noise) is
        lower than the parent's by ``CHI2_MARGIN``: both hypotheses have six unknowns, so this
        is a likelihood ratio. A quiet joint's torque can be many sigma and still under its
        threshold (8 sigma), while the plain residual norm is the noise of every other row
        (the base rows' newtons): there the plain rule never moves the contact. A parent that
        the plain rule finds as good stays the child's rival (the contact is then a guess):
        the move changes the body, not what the data are said to determine.
        """
        taken = {c.joint for c in cands}
        inv = None if self.deepen_sigma is None else 1.0 / self.deepen_sigma[rows]
        chi2_parent = None
        moved = []  # (child, parent, the parent's wrench) where the parent explained as well
        improved = True
        while improved:
            improved = False
            deficit = 6 * len(cands) - fit.rank
            if deficit == 0 and fit.resid_norm <= fit.rounding_floor():
                break  # unique and exact: nothing to improve
            best = None
            for k, c in enumerate(cands):
                if c.kind != "free":
                    continue
                children = [
                    j
                    for j in self.subtree[c.joint][1:]
                    if self.parents[j] == c.joint and j not in active and j not in taken
                ]
                for child in children:
                    trial = list(cands)
                    trial[k] = Candidate(
                        joint=child, kind="free", link=self.robot.joint_first_link(child)
                    )
                    f = self.fit_set(trial, rows, tau_rows, thr_rows, jac)
                    d = 6 * len(trial) - f.rank
                    # better: a lower deficit with the same residual, or the same deficit
                    # with a residual that only the child explains (the quiet joint's row)
                    lower = d < deficit and f.keeps_residual_of(fit)
                    tighter = d <= deficit and AS_WELL * f.resid_norm < fit.resid_norm
                    if inv is not None and not (lower or tighter) and d <= deficit:
                        if chi2_parent is None:
                            chi2_parent = self._chi2(cands, rows, tau_rows, inv)
                        chi2_child = self._chi2(trial, rows, tau_rows, inv)
                        tighter = chi2_child + CHI2_MARGIN < chi2_parent
                    if f.over == 0 and (lower or tighter):
                        key = (d, f.lever, f.resid_norm)
                        if best is None or key < best[0]:
                            best = (key, f, trial, c.joint, child)
            if best is not None:
                _, new_fit, cands, old, new = best
                if fit.keeps_residual_of(new_fit):
                    # the parent explained the data as well (with a rank deficit): a rival
                    k = [c.joint for c in cands].index(new)
                    moved.append((new, old, fit.w[6 * k : 6 * k + 6]))
                fit = new_fit
                taken.discard(old)
                taken.add(new)
                improved = True
                chi2_parent = None
        return fit, cands, moved

    def _chi2(self, cands, rows, tau_rows: np.ndarray, inv: np.ndarray) -> float:
        """Chi-square of the hypothesis ``cands`` (a 6D wrench on each body): the weighted
        least-squares residual sum((r_k / sigma_k)^2), ``inv`` = 1 / sigma on ``rows``."""
        a = np.concatenate([self.jacobian_world(c.joint)[:, rows] for c in cands]).T
        a = a * inv[:, None]
        b = tau_rows * inv
        w = np.linalg.lstsq(a, b, rcond=None)[0]
        r = b - a @ w
        return float(r @ r)

    def _ancestors(self, joint: int) -> list[int]:
        out = []
        j = self.parents[joint]
        while j > 0:
            out.append(int(j))
            j = self.parents[j]
        return out

    def _body_allowed(self, joint: int, allowed_links) -> bool:
        if allowed_links is None:
            return joint in self.body_pieces
        return any(self.pieces[i].link in allowed_links for i in self.body_pieces.get(joint, ()))

    def _add_leaves(self, cands, active, allowed_links) -> None:
        covered = set()
        for c in cands:
            covered.update(self.subtree[c.joint])
        ee_bodies = {c.joint for c in cands if c.kind == "end_effector"}
        for leaf in self.leaves(active):
            if leaf in covered and leaf in {c.joint for c in cands}:
                continue
            if any(e in self.subtree[leaf] for e in ee_bodies):
                continue
            if allowed_links is not None and not any(
                self.pieces[i].link in allowed_links for i in self.pieces_in_subtree(leaf, None)
            ):
                continue
            cands.append(Candidate(joint=leaf, kind="free", link=self.robot.joint_first_link(leaf)))

    def unisolated(self, c: Candidate, w: np.ndarray, method: str, segment: str):
        return ContactEstimate(
            link=c.link,
            point_world=np.full(3, np.nan),
            wrench_world=w.copy(),
            method=method,
            kind="unisolated",
            isolated=False,
            segment=segment,
            body_joint=c.joint,
        )
