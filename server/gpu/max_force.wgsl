// The largest force along a direction, exactly: the optimal allocator's face enumeration
// (server/control/optimal_allocator.rs `max_force_exact`, PHYSICS.md "Force on the particle")
// in f32, one invocation per (cell, direction).
//
// Problem, in the allocator's normalised units (currents over the limit, forces over a scale,
// so every entry is O(1)): with A = u_x Q_x + u_y Q_y and B = v_x Q_x + v_y Q_y, v = u turned by
// 90 deg, maximise r = x^T A x subject to x^T B x = 0, |x_i| <= 1. Every face of the box with 1
// to 3 free coils is searched, by decreasing upper bound, skipping faces whose bound is below
// the best found: closed form on edges; on 2- and 3-dimensional faces the real roots of the
// degree-2m polynomial in the multiplier mu. f32 adds one step the f64 reference does not
// need: each root mu is polished by Newton's method on h(mu) = x(mu)^T B x(mu) with x(mu) from
// a direct solve of the face's linear system, so a root blurred by rounding in the polynomial's
// coefficients still gives a point on the ray.
//
// The face table (FACE_SIGN, FACE_FREE) is prepended by the host from the allocator's own.

struct Params {
    total: u32,
    dirs: u32,
    offset: u32,
    row: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
// 32 per cell: Q_x then Q_y, column-major, scaled.
@group(0) @binding(1) var<storage, read> qs: array<f32>;
@group(0) @binding(2) var<storage, read> dirs: array<vec2<f32>>;
@group(0) @binding(3) var<storage, read_write> out_r: array<f32>;

const TRIM: f32 = 1e-6;
const TOUCH: f32 = 1e-5;
const ROOT_ABS: f32 = 1e-7;
const ROOT_REL: f32 = 5e-7;
const BOX_TOL: f32 = 1e-5;
const RAY_TOL: f32 = 3e-5;
const PRUNE: f32 = 1e-4;
const BIG: f32 = 3.0e38;

struct Poly {
    c: array<f32, 7>,
    len: u32,
}

struct Roots {
    v: array<f32, 12>,
    n: u32,
}

var<private> qa: mat4x4<f32>;
var<private> qb: mat4x4<f32>;
var<private> best_found: bool;
var<private> best_r: f32;
var<private> best_mu: f32;
var<private> best_has_mu: bool;

fn finite(x: f32) -> bool {
    return abs(x) < BIG;
}

fn poly_lin(a: f32, b: f32) -> Poly {
    var p: Poly;
    p.c[0] = a;
    p.c[1] = b;
    p.len = 2u;
    return p;
}

fn poly_eval(p_in: Poly, x: f32) -> f32 {
    var p = p_in;
    var acc = 0.0;
    var k = i32(p.len) - 1;
    loop {
        if k < 0 {
            break;
        }
        acc = acc * x + p.c[k];
        k = k - 1;
    }
    return acc;
}

fn poly_add(a_in: Poly, b_in: Poly) -> Poly {
    var a = a_in;
    var b = b_in;
    var p: Poly;
    p.len = max(a.len, b.len);
    for (var k = 0u; k < 7u; k++) {
        p.c[k] = a.c[k] + b.c[k];
    }
    return p;
}

fn poly_scale(a_in: Poly, s: f32) -> Poly {
    var p = a_in;
    for (var k = 0u; k < 7u; k++) {
        p.c[k] = p.c[k] * s;
    }
    return p;
}

fn poly_sub(a: Poly, b: Poly) -> Poly {
    return poly_add(a, poly_scale(b, -1.0));
}

fn poly_mul(a_in: Poly, b_in: Poly) -> Poly {
    var a = a_in;
    var b = b_in;
    var p: Poly;
    if a.len == 0u || b.len == 0u {
        return p;
    }
    p.len = min(a.len + b.len - 1u, 7u);
    for (var i = 0u; i < a.len; i++) {
        for (var j = 0u; j < b.len; j++) {
            if i + j < 7u {
                p.c[i + j] += a.c[i] * b.c[j];
            }
        }
    }
    return p;
}

fn poly_derivative(a_in: Poly) -> Poly {
    var a = a_in;
    var p: Poly;
    for (var k = 1u; k < a.len; k++) {
        p.c[k - 1u] = a.c[k] * f32(k);
    }
    p.len = select(0u, a.len - 1u, a.len > 0u);
    return p;
}

// Drop leading coefficients that are rounding noise, and normalise the largest to 1 (same
// roots; keeps f32 evaluations at the Cauchy bound finite).
fn poly_trimmed(a_in: Poly) -> Poly {
    var p = a_in;
    var big = 0.0;
    for (var k = 0u; k < p.len; k++) {
        big = max(big, abs(p.c[k]));
    }
    if !(big > 0.0) || !finite(big) {
        var zero: Poly;
        return zero;
    }
    for (var k = 0u; k < 7u; k++) {
        p.c[k] = p.c[k] / big;
    }
    loop {
        if p.len == 0u || abs(p.c[p.len - 1u]) > TRIM {
            break;
        }
        p.c[p.len - 1u] = 0.0;
        p.len = p.len - 1u;
    }
    return p;
}

fn roots_push(r: ptr<function, Roots>, x: f32) {
    if (*r).n < 12u {
        (*r).v[(*r).n] = x;
        (*r).n = (*r).n + 1u;
    }
}

// Roots of a trimmed polynomial of length <= 3.
fn low_roots(p_in: Poly) -> Roots {
    var p = p_in;
    var out: Roots;
    if p.len == 2u {
        roots_push(&out, -p.c[0] / p.c[1]);
    } else if p.len == 3u {
        let a = p.c[2];
        let b = p.c[1];
        let c = p.c[0];
        let disc = b * b - 4.0 * a * c;
        if disc >= 0.0 {
            let sb = select(-1.0, 1.0, b >= 0.0);
            let q = -0.5 * (b + sb * sqrt(disc));
            if q != 0.0 {
                roots_push(&out, q / a);
                roots_push(&out, c / q);
            } else {
                roots_push(&out, 0.0);
            }
        }
    }
    return out;
}

// The root of p in [lo, hi], where p changes sign (p(lo) = f_lo): Newton, safeguarded by
// bisection.
fn bracketed_newton(p: Poly, dp: Poly, lo_in: f32, hi_in: f32, f_lo: f32) -> f32 {
    var lo = lo_in;
    var hi = hi_in;
    let rising = f_lo < 0.0;
    var x = 0.5 * (lo + hi);
    for (var it = 0u; it < 80u; it++) {
        let f = poly_eval(p, x);
        if f == 0.0 {
            return x;
        }
        if (f < 0.0) == rising {
            lo = x;
        } else {
            hi = x;
        }
        let d = poly_eval(dp, x);
        let newton = x - f / d;
        var next = 0.5 * (lo + hi);
        if newton > lo && newton < hi {
            next = newton;
        }
        let tol = ROOT_ABS + ROOT_REL * abs(next);
        if abs(next - x) <= tol || hi - lo <= tol {
            return next;
        }
        x = next;
    }
    return x;
}

// Real roots of the trimmed p (length >= 4) from the sorted real roots of p' (`critical`):
// p is monotone between neighbouring critical points, so each interval holds at most one root.
fn roots_from_critical(p: Poly, critical_in: Roots) -> Roots {
    var pv = p;
    var critical = critical_in;
    var out: Roots;
    let lead = pv.c[pv.len - 1u];
    var bound = 0.0;
    for (var k = 0u; k + 1u < pv.len; k++) {
        bound = max(bound, abs(pv.c[k] / lead));
    }
    bound = bound + 1.0;
    // Keep the critical points inside the bound, sorted.
    var cs: array<f32, 12>;
    var nc = 0u;
    for (var k = 0u; k < critical.n; k++) {
        let c = critical.v[k];
        if abs(c) < bound {
            var at = nc;
            loop {
                if at == 0u || cs[at - 1u] <= c {
                    break;
                }
                cs[at] = cs[at - 1u];
                at = at - 1u;
            }
            cs[at] = c;
            nc = nc + 1u;
        }
    }
    let dp = poly_derivative(p);
    var scale = 0.0;
    for (var k = 0u; k < pv.len; k++) {
        scale = max(scale, abs(pv.c[k]));
    }
    var lo = -bound;
    var f_lo = poly_eval(p, lo);
    for (var k = 0u; k <= nc; k++) {
        var hi = bound;
        if k < nc {
            hi = cs[k];
        }
        let f_hi = poly_eval(p, hi);
        if f_lo == 0.0 {
            roots_push(&out, lo);
        } else if sign(f_lo) != sign(f_hi) && f_hi != 0.0 {
            roots_push(&out, bracketed_newton(p, dp, lo, hi, f_lo));
        }
        if k < nc {
            let magnitude = scale * pow(1.0 + abs(hi), f32(pv.len - 1u));
            if f_hi == 0.0 || abs(f_hi) <= TOUCH * magnitude {
                roots_push(&out, hi);
            }
        }
        lo = hi;
        f_lo = f_hi;
    }
    return out;
}

// Real roots of p (degree <= 6): the chain of derivatives down to a quadratic, then upwards,
// each level's roots bracketing the next (the f64 reference recurses; WGSL has no recursion).
fn real_roots(p: Poly) -> Roots {
    var chain: array<Poly, 7>;
    chain[0] = poly_trimmed(p);
    var level = 0u;
    loop {
        if chain[level].len <= 3u || level >= 6u {
            break;
        }
        chain[level + 1u] = poly_trimmed(poly_derivative(chain[level]));
        level = level + 1u;
    }
    var roots = low_roots(chain[level]);
    loop {
        if level == 0u {
            break;
        }
        level = level - 1u;
        roots = roots_from_critical(chain[level], roots);
    }
    return roots;
}

fn max4(x: vec4<f32>) -> f32 {
    let a = abs(x);
    return max(max(a.x, a.y), max(a.z, a.w));
}

// Keep x if it is in the box, on the ray (x^T B x = 0 to rounding) and gives more force.
fn consider(x: vec4<f32>, mu: f32, has_mu: bool) {
    if !(max4(x) <= 1.0 + BOX_TOL) {
        return;
    }
    let xc = clamp(x, vec4<f32>(-1.0), vec4<f32>(1.0));
    let r = dot(xc, qa * xc);
    let off = dot(xc, qb * xc);
    if !(r > 0.0 && abs(off) <= RAY_TOL * (1.0 + r)) {
        return;
    }
    if !best_found || r > best_r {
        best_found = true;
        best_r = r;
        best_mu = mu;
        best_has_mu = has_mu && finite(mu);
    }
}

fn prune_below() -> f32 {
    if best_found {
        return best_r * (1.0 - PRUNE);
    }
    return -BIG;
}

// Upper bound of x^T M x over face k (see the reference's `face_bound`).
fn face_bound(m_in: mat4x4<f32>, k: u32) -> f32 {
    var m = m_in;
    let s = FACE_SIGN[k];
    let fr = FACE_FREE[k];
    var ms = m * s;
    var bound = dot(s, ms);
    for (var a = 0u; a < fr.w; a++) {
        let f = fr[a];
        bound += 2.0 * abs(ms[f]) + max(m[f][f], 0.0);
        for (var b = a + 1u; b < fr.w; b++) {
            bound += 2.0 * abs(m[f][fr[b]]);
        }
    }
    return bound;
}

struct FaceSolve {
    // The free coils' values at their places, zero elsewhere.
    t: vec4<f32>,
    ok: bool,
}

// Solve M_ff t = rhs_f on face `fr` (Cramer's rule; unused rows padded with the identity).
fn face_solve(m_in: mat4x4<f32>, fr: vec4<u32>, rhs_in: vec4<f32>) -> FaceSolve {
    var m = m_in;
    var rhs = rhs_in;
    var cols: array<vec3<f32>, 3>;
    var r: vec3<f32>;
    for (var c = 0u; c < 3u; c++) {
        var col = vec3<f32>(0.0);
        for (var row = 0u; row < 3u; row++) {
            if row < fr.w && c < fr.w {
                col[row] = m[fr[c]][fr[row]];
            } else if row == c {
                col[row] = 1.0;
            }
        }
        cols[c] = col;
        if c < fr.w {
            r[c] = rhs[fr[c]];
        }
    }
    var out: FaceSolve;
    let d = determinant(mat3x3<f32>(cols[0], cols[1], cols[2]));
    if d == 0.0 || !finite(d) {
        return out;
    }
    let t0 = determinant(mat3x3<f32>(r, cols[1], cols[2])) / d;
    let t1 = determinant(mat3x3<f32>(cols[0], r, cols[2])) / d;
    let t2 = determinant(mat3x3<f32>(cols[0], cols[1], r)) / d;
    let ts = array<f32, 3>(t0, t1, t2);
    var t = vec4<f32>(0.0);
    for (var k = 0u; k < fr.w; k++) {
        t[fr[k]] = ts[k];
    }
    out.t = t;
    out.ok = finite(t0) && finite(t1) && finite(t2);
    return out;
}

// The face's Lagrange point at multiplier mu: (A + mu B)_ff t = -((A + mu B) s)_f.
fn lagrange_point(s: vec4<f32>, fr: vec4<u32>, mu: f32) -> FaceSolve {
    let m = qa + qb * mu;
    var sol = face_solve(m, fr, -(m * s));
    sol.t = sol.t + s;
    return sol;
}

// Newton on h(mu) = x(mu)^T B x(mu): dx/dmu = -(M_ff)^-1 (B x)_f, dh/dmu = 2 (B x) . dx.
fn polish(s: vec4<f32>, fr: vec4<u32>, mu0: f32) -> f32 {
    var mu = mu0;
    var best = mu0;
    var best_h = BIG;
    for (var it = 0u; it < 4u; it++) {
        let m = qa + qb * mu;
        var sol = face_solve(m, fr, -(m * s));
        if !sol.ok {
            break;
        }
        let x = sol.t + s;
        let bx = qb * x;
        let h = dot(x, bx);
        if abs(h) < best_h {
            best_h = abs(h);
            best = mu;
        }
        let dsol = face_solve(m, fr, -bx);
        if !dsol.ok {
            break;
        }
        let dh = 2.0 * dot(bx, dsol.t);
        if dh == 0.0 || !finite(dh) {
            break;
        }
        let step = h / dh;
        mu = mu - step;
        if abs(step) <= 1e-7 * (1.0 + abs(mu)) {
            break;
        }
    }
    return best;
}

fn search_face(k: u32) {
    let s = FACE_SIGN[k];
    let fr = FACE_FREE[k];
    var a_s = qa * s;
    var b_s = qb * s;
    if fr.w == 1u {
        let f = fr.x;
        var b = qb;
        var p: Poly;
        p.c[0] = dot(s, b_s);
        p.c[1] = 2.0 * b_s[f];
        p.c[2] = b[f][f];
        p.len = 3u;
        var roots = real_roots(p);
        for (var i = 0u; i < roots.n; i++) {
            var x = s;
            x[f] = roots.v[i];
            var ax = qa * x;
            var bx = qb * x;
            consider(x, -ax[f] / bx[f], bx[f] != 0.0);
        }
        return;
    }
    var a = qa;
    var b = qb;
    // Entries of (A + mu B)_ff and the right side -(A + mu B)_fp s as polynomials in mu.
    var e: array<Poly, 9>;
    var rhs: array<Poly, 3>;
    for (var r = 0u; r < fr.w; r++) {
        for (var c = 0u; c < fr.w; c++) {
            e[r * 3u + c] = poly_lin(a[fr[c]][fr[r]], b[fr[c]][fr[r]]);
        }
        rhs[r] = poly_lin(-a_s[fr[r]], -b_s[fr[r]]);
    }
    var n: array<Poly, 3>;
    var d: Poly;
    if fr.w == 2u {
        d = poly_sub(poly_mul(e[0], e[4]), poly_mul(e[1], e[1]));
        n[0] = poly_sub(poly_mul(e[4], rhs[0]), poly_mul(e[1], rhs[1]));
        n[1] = poly_sub(poly_mul(e[0], rhs[1]), poly_mul(e[1], rhs[0]));
    } else {
        let c00 = poly_sub(poly_mul(e[4], e[8]), poly_mul(e[5], e[5]));
        let c01 = poly_sub(poly_mul(e[5], e[2]), poly_mul(e[1], e[8]));
        let c02 = poly_sub(poly_mul(e[1], e[5]), poly_mul(e[4], e[2]));
        let c11 = poly_sub(poly_mul(e[0], e[8]), poly_mul(e[2], e[2]));
        let c12 = poly_sub(poly_mul(e[1], e[2]), poly_mul(e[0], e[5]));
        let c22 = poly_sub(poly_mul(e[0], e[4]), poly_mul(e[1], e[1]));
        d = poly_add(poly_add(poly_mul(e[0], c00), poly_mul(e[1], c01)), poly_mul(e[2], c02));
        n[0] = poly_add(poly_add(poly_mul(c00, rhs[0]), poly_mul(c01, rhs[1])), poly_mul(c02, rhs[2]));
        n[1] = poly_add(poly_add(poly_mul(c01, rhs[0]), poly_mul(c11, rhs[1])), poly_mul(c12, rhs[2]));
        n[2] = poly_add(poly_add(poly_mul(c02, rhs[0]), poly_mul(c12, rhs[1])), poly_mul(c22, rhs[2]));
    }
    // x(mu) d(mu) as polynomials; g(mu) = (x d)^T B (x d).
    var xp: array<Poly, 4>;
    for (var i = 0u; i < 4u; i++) {
        xp[i] = poly_scale(d, s[i]);
    }
    for (var kk = 0u; kk < fr.w; kk++) {
        xp[fr[kk]] = n[kk];
    }
    var g: Poly;
    for (var r = 0u; r < 4u; r++) {
        g = poly_add(g, poly_scale(poly_mul(xp[r], xp[r]), b[r][r]));
        for (var c = r + 1u; c < 4u; c++) {
            g = poly_add(g, poly_scale(poly_mul(xp[r], xp[c]), 2.0 * b[c][r]));
        }
    }
    var roots = real_roots(g);
    for (var i = 0u; i < roots.n; i++) {
        let mu = polish(s, fr, roots.v[i]);
        let sol = lagrange_point(s, fr, mu);
        if sol.ok {
            consider(sol.t, mu, true);
        }
    }
    // Points where the constraint's gradient vanishes on the face: B_ff t = -(B s)_f.
    let sing = face_solve(qb, fr, -b_s);
    if sing.ok {
        consider(sing.t + s, 0.0, false);
    }
}

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let idx = params.offset + gid.x + gid.y * params.row;
    if idx >= params.total {
        return;
    }
    let cell = idx / params.dirs;
    let u = dirs[idx % params.dirs];
    let v = vec2<f32>(-u.y, u.x);
    let base = cell * 32u;
    var qx: mat4x4<f32>;
    var qy: mat4x4<f32>;
    for (var c = 0u; c < 4u; c++) {
        qx[c] = vec4<f32>(qs[base + c * 4u], qs[base + c * 4u + 1u], qs[base + c * 4u + 2u], qs[base + c * 4u + 3u]);
        let o = base + 16u + c * 4u;
        qy[c] = vec4<f32>(qs[o], qs[o + 1u], qs[o + 2u], qs[o + 3u]);
    }
    qa = qx * u.x + qy * u.y;
    qb = qx * v.x + qy * v.y;
    best_found = false;
    best_r = 0.0;
    best_mu = 0.0;
    best_has_mu = false;
    var bounds: array<f32, 32>;
    for (var k = 0u; k < 32u; k++) {
        bounds[k] = face_bound(qa, k);
    }
    for (var it = 0u; it < 32u; it++) {
        var kmax = 0u;
        var bmax = -BIG;
        for (var k = 0u; k < 32u; k++) {
            if bounds[k] > bmax {
                bmax = bounds[k];
                kmax = k;
            }
        }
        if bmax <= -BIG || bmax < prune_below() {
            break;
        }
        bounds[kmax] = -BIG;
        if best_has_mu && face_bound(qa + qb * best_mu, kmax) < prune_below() {
            continue;
        }
        search_face(kmax);
    }
    out_r[idx] = select(0.0, best_r, best_found);
}
