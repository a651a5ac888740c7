"""Taichi kernels for the pointwise half of the Polonsky-Keer conjugate-gradient contact iteration.

The FFT convolutions (u = K*p, r = K*t) run in torch between these kernels. Reductions are deterministic:
each row is summed serially into its slot of `A` (rows in parallel), then one serial pass adds the rows, so the
same input gives the same bits whatever the thread count. Accumulators are float64, declared as ti.f64(0.0):
a bare 0.0 literal would be float32 under default_fp=f32.

All window arrays travel as planes of one float32 tensor `S` [N_PLANES, wy, wx] and the row sums and scalars as
one float64 tensor `A` [wy + 1, N_SCALARS] (rows 0..wy-1: per-row partial sums; row wy: the scalars below), because
each ndarray argument costs Taichi ~0.2 ms of Python overhead per launch.

Each kernel is a sequence of stages (one ti.func): passes over the rows (parallel) and serial totals. On a CPU with
one thread, or a window too small to share out, `serial=True` nests those stages in one serial loop, one task: every
parallel loop is a task Taichi dispatches (~50-70 us each on this 2-core VM, the kernel's whole cost on a solve
window of ~5,000 cells: 304 -> 92 us), the arithmetic and its order are the same, so are the bits.
"""
import taichi as ti

import tacsim.taichi_frontend  # noqa: F401  (before the kernels below: faster kernel building)

H0, U, P, G, T, POLD, R = range(7)
N_PLANES = 7
G_OLD, FLAG, LOAD, AREA, SHIFT, TAU, EPS, NCONT, MODE, DEPTH, FORCE, BETA = range(12)
N_SCALARS = 12
MODE_LOAD, MODE_DEPTH = 0, 1


# -- gap_and_direction's stages ----------------------------------------------------------------------------
@ti.func
def _contact_row(S: ti.template(), A: ti.template(), i: ti.i32):
    s = ti.f64(0.0)
    c = ti.f64(0.0)
    for j in range(S.shape[2]):
        if S[P, i, j] > 0:
            s += ti.cast(S[U, i, j], ti.f64) + ti.cast(S[H0, i, j], ti.f64)
            c += 1.0
    A[i, 0] = s
    A[i, 1] = c


@ti.func
def _shift_total(A: ti.template(), ny: ti.i32):
    s = ti.f64(0.0)
    c = ti.f64(0.0)
    for i in range(ny):
        s += A[i, 0]
        c += A[i, 1]
    A[ny, NCONT] = c
    if A[ny, MODE] == MODE_LOAD:
        if c > 0:
            A[ny, SHIFT] = s / c
    else:
        A[ny, SHIFT] = A[ny, DEPTH]


@ti.func
def _gap_row(S: ti.template(), A: ti.template(), i: ti.i32, ny: ti.i32):
    shift = ti.cast(A[ny, SHIFT], ti.f32)
    gg = ti.f64(0.0)
    for j in range(S.shape[2]):
        gij = S[U, i, j] + S[H0, i, j] - shift
        S[G, i, j] = gij
        if S[P, i, j] > 0:
            gg += ti.cast(gij, ti.f64) * gij
    A[i, 2] = gg


@ti.func
def _beta_total(A: ti.template(), ny: ti.i32):
    G = ti.f64(0.0)
    for i in range(ny):
        G += A[i, 2]
    beta = ti.f64(0.0)
    if A[ny, G_OLD] > 0:
        beta = A[ny, FLAG] * G / A[ny, G_OLD]
    A[ny, G_OLD] = G
    A[ny, BETA] = beta


@ti.func
def _direction_row(S: ti.template(), A: ti.template(), i: ti.i32, ny: ti.i32):
    beta = ti.cast(A[ny, BETA], ti.f32)
    for j in range(S.shape[2]):
        if S[P, i, j] > 0:
            S[T, i, j] = S[G, i, j] + beta * S[T, i, j]
        else:
            S[T, i, j] = 0.0


@ti.func
def _gap_and_direction_stages(S: ti.template(), A: ti.template(), ny: ti.i32):
    for i in range(ny):
        _contact_row(S, A, i)
    ti.loop_config(serialize=True)
    for _ in range(1):
        _shift_total(A, ny)
    for i in range(ny):
        _gap_row(S, A, i, ny)
    ti.loop_config(serialize=True)
    for _ in range(1):
        _beta_total(A, ny)
    for i in range(ny):
        _direction_row(S, A, i, ny)


@ti.kernel
def gap_and_direction(S: ti.types.ndarray(dtype=ti.f32, ndim=3), A: ti.types.ndarray(dtype=ti.f64, ndim=2),
                      serial: ti.template()):
    """g = u + h0 - shift (shift = mean over the contact set in load control, the depth in depth control);
    t = g + beta t on the contact set (conjugate direction), 0 elsewhere. serial: one task (module docstring)."""
    ny = S.shape[1]
    if ti.static(serial):
        ti.loop_config(serialize=True)
        for _ in range(1):   # the stages' loops nested in one serial loop: one task
            _gap_and_direction_stages(S, A, ny)
    else:
        _gap_and_direction_stages(S, A, ny)


# -- step_and_project's stages -----------------------------------------------------------------------------
@ti.func
def _r_row(S: ti.template(), A: ti.template(), i: ti.i32):
    sr = ti.f64(0.0)
    for j in range(S.shape[2]):
        if S[P, i, j] > 0:
            sr += S[R, i, j]
    A[i, 0] = sr


@ti.func
def _rbar_total(A: ti.template(), ny: ti.i32):
    sr = ti.f64(0.0)
    for i in range(ny):
        sr += A[i, 0]
    rbar = ti.cast(0.0, ti.f64)
    if A[ny, MODE] == MODE_LOAD and A[ny, NCONT] > 0:
        rbar = sr / A[ny, NCONT]
    A[ny, TAU] = rbar  # temporarily holds the mean of r


@ti.func
def _tau_row(S: ti.template(), A: ti.template(), i: ti.i32, ny: ti.i32):
    rbar = ti.cast(A[ny, TAU], ti.f32)
    sgt = ti.f64(0.0)
    srt = ti.f64(0.0)
    for j in range(S.shape[2]):
        if S[P, i, j] > 0:
            sgt += ti.cast(S[G, i, j], ti.f64) * S[T, i, j]
            srt += ti.cast(S[R, i, j] - rbar, ti.f64) * S[T, i, j]
    A[i, 0] = sgt
    A[i, 1] = srt


@ti.func
def _tau_total(A: ti.template(), ny: ti.i32):
    sgt = ti.f64(0.0)
    srt = ti.f64(0.0)
    for i in range(ny):
        sgt += A[i, 0]
        srt += A[i, 1]
    tau = ti.f64(0.0)
    if srt != 0:
        tau = sgt / srt
    A[ny, TAU] = tau


@ti.func
def _project_row(S: ti.template(), A: ti.template(), i: ti.i32, ny: ti.i32):
    tau = ti.cast(A[ny, TAU], ti.f32)
    sp = ti.f64(0.0)
    nol = ti.f64(0.0)
    for j in range(S.shape[2]):
        po = S[P, i, j]
        S[POLD, i, j] = po
        pn = po - tau * S[T, i, j]
        if pn < 0:
            pn = 0.0
        if pn == 0 and S[G, i, j] < 0:
            pn = -tau * S[G, i, j]
            nol += 1.0
        S[P, i, j] = pn
        sp += pn
    A[i, 0] = sp
    A[i, 1] = nol


@ti.func
def _scale_total(A: ti.template(), ny: ti.i32):
    sp = ti.f64(0.0)
    nol = ti.f64(0.0)
    for i in range(ny):
        sp += A[i, 0]
        nol += A[i, 1]
    scale = ti.cast(1.0, ti.f64)
    if A[ny, MODE] == MODE_LOAD and sp > 0:
        scale = A[ny, LOAD] / (A[ny, AREA] * sp)
    A[ny, FLAG] = 1.0
    if nol > 0:
        A[ny, FLAG] = 0.0
    A[ny, BETA] = scale  # temporarily holds the load scale


@ti.func
def _rescale_row(S: ti.template(), A: ti.template(), i: ti.i32, ny: ti.i32):
    scale = ti.cast(A[ny, BETA], ti.f32)
    d = ti.f64(0.0)
    s = ti.f64(0.0)
    for j in range(S.shape[2]):
        pn = S[P, i, j] * scale
        S[P, i, j] = pn
        d += ti.abs(ti.cast(pn, ti.f64) - S[POLD, i, j])
        s += pn
    A[i, 0] = d
    A[i, 1] = s


@ti.func
def _eps_total(A: ti.template(), ny: ti.i32):
    d = ti.f64(0.0)
    s = ti.f64(0.0)
    for i in range(ny):
        d += A[i, 0]
        s += A[i, 1]
    A[ny, FORCE] = s * A[ny, AREA]
    A[ny, EPS] = 0.0
    if s > 0:
        A[ny, EPS] = d / s


@ti.func
def _step_and_project_stages(S: ti.template(), A: ti.template(), ny: ti.i32):
    for i in range(ny):
        _r_row(S, A, i)
    ti.loop_config(serialize=True)
    for _ in range(1):
        _rbar_total(A, ny)
    for i in range(ny):
        _tau_row(S, A, i, ny)
    ti.loop_config(serialize=True)
    for _ in range(1):
        _tau_total(A, ny)
    for i in range(ny):
        _project_row(S, A, i, ny)
    ti.loop_config(serialize=True)
    for _ in range(1):
        _scale_total(A, ny)
    for i in range(ny):
        _rescale_row(S, A, i, ny)
    ti.loop_config(serialize=True)
    for _ in range(1):
        _eps_total(A, ny)


@ti.kernel
def step_and_project(S: ti.types.ndarray(dtype=ti.f32, ndim=3), A: ti.types.ndarray(dtype=ti.f64, ndim=2),
                     serial: ti.template()):
    """Step length tau from (g, t, r = K t), p <- max(p - tau t, 0), re-activate overlapping points
    (p = 0, g < 0), rescale to the target load (load control), and the relative change eps. serial: one task."""
    ny = S.shape[1]
    if ti.static(serial):
        ti.loop_config(serialize=True)
        for _ in range(1):
            _step_and_project_stages(S, A, ny)
    else:
        _step_and_project_stages(S, A, ny)
