"""Batched frictionless force-controlled presses of one sensor: the GPU path of `tacsim generate --batch N`.

The single press (tacsim.mechanics.contact) runs one Polonsky-Keer conjugate-gradient solve at a time, its
pointwise work in Taichi kernels launched from Python: on a GPU each press is then a few hundred tiny launches.
Here the presses whose solve windows have one shape (the same window as the single press's) are solved together:
every step of the iteration is one torch operation over the whole group [B, wy, wx]: batched FFT convolutions and
masked reductions, on CUDA when torch has it (`tacsim.runtime.device()`), else on the CPU. It is the same
algorithm and stopping rule, so a batched press agrees with the single press within the solver tolerance (a
test checks forces, depths, fields and rendered frames); a press whose contact reaches its window's edge is
solved again alone. Presses without contact, depth control, shear or friction go the single-press way.
"""
import math

import torch

from tacsim.mechanics.contact import ContactSolution, _window_for
from tacsim.mechanics.engine import DEFAULT_TOL, PressResult, press, press_result, press_setup


def press_batch(sensor, probe_zs, forces, tol=DEFAULT_TOL):
    """PressResults of frictionless presses of `probe_zs` (height fields on sensor.grid) at `forces` (N), solved
    together; the same results as `press(sensor, z, force=f)` within the solver tolerance."""
    forces = [float(f) for f in forces]
    if len(probe_zs) != len(forces):
        raise ValueError(f"press_batch: {len(probe_zs)} height fields but {len(forces)} forces")
    out = [None] * len(forces)
    setups, todo = {}, []
    for k, (z, f) in enumerate(zip(probe_zs, forces)):
        setup = press_setup(sensor, z, force=f, tol=tol)
        if isinstance(setup, PressResult):
            out[k] = setup  # no contact
        else:
            setups[k] = setup
            todo.append(k)
    if todo:
        # presses with one solver (a curved gel's local thickness picks one per press) whose windows have one shape
        # are solved together (windows are rounded to 16 cells, so a batch has few shapes): a shared larger window
        # would cost FFT work and change nothing
        starts = {k: _window(setups[k].solver, setups[k].hc, forces[k]) for k in todo}

        def group_key(k):
            i0, i1, j0, j1 = starts[k][1]
            return setups[k].solver.layer.h, i1 - i0, j1 - j0

        sols = {}
        for key in sorted({group_key(k) for k in todo}):
            group = [k for k in todo if group_key(k) == key]
            sols.update(zip(group, _solve(setups[group[0]].solver, [setups[k].hc for k in group],
                                          [forces[k] for k in group], [starts[k] for k in group])))
        for k in todo:
            sol = sols[k]
            # a contact at its window's edge (its first window was too small): the single press grows the window
            out[k] = press(sensor, probe_zs[k], force=forces[k], tol=tol) if sol is None else \
                press_result(sensor, setups[k], sol, forces[k])
    return out


def _window(solver, hc, force):
    """(start approach, solve window) of a press: ContactSolver.solve's start and first window."""
    start, reach = solver.start(hc, force)
    return start, _window_for(hc, reach)


def _solve(solver, hcs, forces, starts_wins):
    """The batched CG on windows of one shape (the steps of contact_kernels.gap_and_direction / step_and_project
    as torch operations over the batch). Returns a ContactSolution per press, or None where the contact touches an
    inner window edge."""
    wins = [w for _, w in starts_wins]
    (i0, i1, j0, j1) = wins[0]
    wy, wx = i1 - i0, j1 - j0
    H0 = torch.stack([hc[a:b, c:d] for hc, (a, b, c, d) in zip(hcs, wins)])
    B = H0.shape[0]
    dA = solver.dx ** 2
    dev = H0.device
    F = torch.tensor(forces, dtype=torch.float64, device=dev)
    fshape, spec = solver.conv._spec((wy, wx), (wy, wx), ("n",))
    K = spec["n"]

    def conv(a):
        return torch.fft.irfft2(torch.fft.rfft2(a, s=fshape) * K, s=fshape)[..., :wy, :wx]

    def total(a):  # float64 sums over each window, as the Taichi kernels accumulate
        return a.double().sum(dim=(-2, -1))

    starts = torch.tensor([st for st, _ in starts_wins], dtype=torch.float32, device=dev).clamp(min=1e-6)
    inside = H0 < starts[:, None, None]
    empty = ~inside.any(dim=(-2, -1))
    if bool(empty.any()):
        inside = torch.where(empty[:, None, None], H0 <= H0.amin(dim=(-2, -1), keepdim=True), inside)
    P = inside.float()
    P = P * (F / (dA * total(P))).float()[:, None, None]
    T = torch.zeros_like(P)
    g_old = torch.zeros(B, dtype=torch.float64, device=dev)
    flag = torch.zeros(B, dtype=torch.float64, device=dev)
    active = torch.ones(B, dtype=torch.bool, device=dev)
    iters = torch.zeros(B, dtype=torch.int64, device=dev)
    for it in range(1, solver.max_iter + 1):
        U = conv(P)
        c = P > 0
        n = total(c.float())
        shift = torch.where(n > 0, total((U + H0) * c) / n.clamp(min=1), torch.zeros_like(n)).float()
        G = U + H0 - shift[:, None, None]
        g = total(G * G * c)
        beta = torch.where(g_old > 0, flag * g / g_old.clamp(min=1e-300), torch.zeros_like(g))
        T_new = torch.where(c, G + beta.float()[:, None, None] * T, torch.zeros_like(T))
        R = conv(T_new)
        rbar = torch.where(n > 0, total(R * c) / n.clamp(min=1), torch.zeros_like(n)).float()
        sgt = total(G * T_new * c)
        srt = total((R - rbar[:, None, None]) * T_new * c)
        tau = torch.where(srt != 0, sgt / torch.where(srt != 0, srt, torch.ones_like(srt)), torch.zeros_like(srt))
        tauf = tau.float()[:, None, None]
        Pn = (P - tauf * T_new).clamp(min=0)
        overlap = (Pn == 0) & (G < 0)
        Pn = torch.where(overlap, -tauf * G, Pn)
        sp = total(Pn)
        target = F
        if solver.large_strain:  # as ContactSolver._solve_window: force / s(depth, area) at the current estimate
            target = F / torch.tensor([solver.stiffening(a, k * dA) for a, k in zip(shift.tolist(), n.tolist())],
                                      dtype=torch.float64, device=dev)
        scale = torch.where(sp > 0, target / (dA * sp.clamp(min=1e-300)), torch.ones_like(sp)).float()
        Pn = Pn * scale[:, None, None]
        eps = total((Pn - P).abs()) / total(Pn).clamp(min=1e-300)
        # converged presses keep their state; the others step
        a3 = active[:, None, None]
        P, T = torch.where(a3, Pn, P), torch.where(a3, T_new, T)
        g_old = torch.where(active, g, g_old)
        flag = torch.where(active, (~overlap.any(dim=(-2, -1))).double(), flag)
        iters = torch.where(active, torch.full_like(iters, it), iters)
        active = active & ~((eps < solver.tol) & (it > 1))
        if not bool(active.any()):
            break
    U = conv(P)
    out = []
    for b in range(B):
        p, win = P[b], wins[b]
        cb = p > 0
        approach = float((U[b] + H0[b])[cb].double().mean()) if bool(cb.any()) else 0.0
        linear_force = float(p.double().sum()) * dA
        stiff = forces[b] / linear_force if solver.large_strain and linear_force > 0 else 1.0  # as the single press
        sol = ContactSolution(p.clone(), win, approach, linear_force, int(iters[b]), not bool(active[b]), stiff)
        at_edge = not math.isfinite(approach) or solver._needs_bigger(hcs[b], sol, approach)
        out.append(None if at_edge else sol)
    return out

