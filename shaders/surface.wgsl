// Surface: a factorized BTF as a material that any shader evaluates per pixel
// (src/gpu/surface.rs owns the host side and documents the layout).
//
// This file is a library, not a whole shader: the host substitutes {{G}} (the bind group
// the caller gives the material), {{P}} (a name prefix, so that two materials can share
// one module) and the color model's constants, and repeats the block between the
// "per channel" markers for the channels y, u and v ({{C}}). The caller appends its own
// entry points and calls
//
//   {{P}}_rgb(uv, view, light) -> vec3<f32>        linear RGB
//   {{P}}_channels(uv, view, light) -> vec3<f32>   the stored channels (log Y, U/Y, V/Y
//                                                  for model 11), before the color model
//
// with texture coordinates uv (wrapped; u along the texel columns, v down the rows, row
// 0 at v = 0) and unit view and light vectors in the material's local frame (x along the
// columns, y up the rows, z the normal). A light at or below the horizon gives black, a
// view below it is clamped to it.
//
// Per channel the value is sum_ij wv_i wl_j U[(view_i * lights + light_j)] . SxV[texel]:
// up to 3 view and 3 light directions with barycentric weights on the triangulated
// hemisphere (src/directions/interpolate.rs), found through a grid over the projected
// disk: each cell lists the triangles that overlap it and, outside the hull, the hull
// edges that can be nearest (a point beyond the hull gets the nearest point on an edge,
// a blend of two, as on the CPU).
//
// Tables (array<u32>), per direction set s (0 views, 1 lights), header words at 8 s:
//   0 mode (0 triangulated, 1 a single direction, 2 the nearest two by angle, 1 / a^2)
//   1 directions, 2 grid cells per side n, 3 cell starts (n * n + 1), 4 cell lists,
//   5 primitives (12 words: a, b, c or NONE for an edge a-b, a pad, then the projected
//   points of a, b, c as f32 bits, 2 pads: one cell's work reads one run), 6 projected points
//   (2 f32 bits each), 7 f32 bits of the grid's half extent (it covers [-r, r]^2).

struct {{P}}_Params {
    width: u32,
    height: u32,
    k_y: u32,
    k_u: u32,
    k_v: u32,
    model: u32,
    lights: u32,
    _pad: u32,
};

struct {{P}}_Weights {
    idx: vec3<u32>,
    w: vec3<f32>,
};

// Rows of the 3 x 3 taps (view i in r_i, light j in component j) and their weights.
struct {{P}}_Taps {
    r0: vec3<u32>,
    r1: vec3<u32>,
    r2: vec3<u32>,
    w0: vec3<f32>,
    w1: vec3<f32>,
    w2: vec3<f32>,
};

@group({{G}}) @binding(0) var<uniform> {{P}}_params: {{P}}_Params;
@group({{G}}) @binding(1) var<storage, read> {{P}}_tables: array<u32>;
@group({{G}}) @binding(2) var<storage, read> {{P}}_u_y: array<f32>;
@group({{G}}) @binding(3) var<storage, read> {{P}}_u_u: array<f32>;
@group({{G}}) @binding(4) var<storage, read> {{P}}_u_v: array<f32>;
@group({{G}}) @binding(5) var<storage, read> {{P}}_sxv_y: array<f32>;
@group({{G}}) @binding(6) var<storage, read> {{P}}_sxv_u: array<f32>;
@group({{G}}) @binding(7) var<storage, read> {{P}}_sxv_v: array<f32>;

const {{P}}_NONE: u32 = 0xffffffffu;
const {{P}}_EPS: f32 = {{EPS}};
const {{P}}_KR_V: f32 = {{KR_V}};
const {{P}}_KG_U: f32 = {{KG_U}};
const {{P}}_KG_V: f32 = {{KG_V}};
const {{P}}_KB_U: f32 = {{KB_U}};
const {{P}}_SNAP: f32 = {{SNAP}};

fn {{P}}_point(s: u32, i: u32) -> vec2<f32> {
    let o = {{P}}_tables[8u * s + 6u] + 2u * i;
    return vec2<f32>(bitcast<f32>({{P}}_tables[o]), bitcast<f32>({{P}}_tables[o + 1u]));
}

// The azimuthal equidistant projection (theta cos phi, theta sin phi) of a unit vector.
fn {{P}}_project(d: vec3<f32>) -> vec2<f32> {
    let r = length(d.xy);
    let theta = atan2(r, d.z);
    if (r <= 0.0) {
        return vec2<f32>(0.0, 0.0);
    }
    return d.xy * (theta / r);
}

// The unit vector of a projected point.
fn {{P}}_unproject(p: vec2<f32>) -> vec3<f32> {
    let theta = length(p);
    if (theta <= 0.0) {
        return vec3<f32>(0.0, 0.0, 1.0);
    }
    let s = sin(theta) / theta;
    return vec3<f32>(p * s, cos(theta));
}

fn {{P}}_angle(a: vec3<f32>, b: vec3<f32>) -> f32 {
    return atan2(length(cross(a, b)), dot(a, b));
}

// Weights of direction d (unit vector, upper hemisphere) over set s.
fn {{P}}_weights(s: u32, d: vec3<f32>) -> {{P}}_Weights {
    let h = 8u * s;
    let mode = {{P}}_tables[h];
    let count = {{P}}_tables[h + 1u];
    var out: {{P}}_Weights;
    out.idx = vec3<u32>(0u, 0u, 0u);
    out.w = vec3<f32>(1.0, 0.0, 0.0);
    if (mode == 1u || count <= 1u) {
        return out;
    }
    if (mode == 2u) {
        // The nearest two by angle, weighted 1 / angle^2 (the CPU's fallback).
        var a0 = 1e30;
        var a1 = 1e30;
        var i0 = 0u;
        var i1 = 0u;
        for (var i = 0u; i < count; i = i + 1u) {
            let a = {{P}}_angle(d, {{P}}_unproject({{P}}_point(s, i)));
            if (a < a0) {
                a1 = a0;
                i1 = i0;
                a0 = a;
                i0 = i;
            } else if (a < a1) {
                a1 = a;
                i1 = i;
            }
        }
        if (a0 <= {{P}}_SNAP) {
            out.idx = vec3<u32>(i0, 0u, 0u);
            return out;
        }
        let w0 = 1.0 / max(a0 * a0, {{P}}_SNAP * {{P}}_SNAP);
        let w1 = 1.0 / max(a1 * a1, {{P}}_SNAP * {{P}}_SNAP);
        out.idx = vec3<u32>(i0, i1, 0u);
        out.w = vec3<f32>(w0, w1, 0.0) / (w0 + w1);
        return out;
    }
    let p = {{P}}_project(d);
    let n = {{P}}_tables[h + 2u];
    let r = bitcast<f32>({{P}}_tables[h + 7u]);
    let cell = clamp(vec2<i32>(floor((p + vec2<f32>(r, r)) / (2.0 * r) * f32(n))), vec2<i32>(0, 0), vec2<i32>(i32(n) - 1, i32(n) - 1));
    let c = u32(cell.y) * n + u32(cell.x);
    let starts = {{P}}_tables[h + 3u];
    let lists = {{P}}_tables[h + 4u];
    let prims = {{P}}_tables[h + 5u];
    let first = {{P}}_tables[starts + c];
    let last = {{P}}_tables[starts + c + 1u];
    // The triangle that holds p best (largest smallest weight), and the nearest edge.
    var best_min = -1e30;
    var best_tri = vec3<u32>(0u, 0u, 0u);
    var best_w = vec3<f32>(1.0, 0.0, 0.0);
    var edge_dist = 1e30;
    var edge_idx = vec3<u32>(0u, 0u, 0u);
    var edge_w = vec3<f32>(1.0, 0.0, 0.0);
    for (var e = first; e < last; e = e + 1u) {
        let q = prims + 12u * {{P}}_tables[lists + e];
        let ia = {{P}}_tables[q];
        let ib = {{P}}_tables[q + 1u];
        let ic = {{P}}_tables[q + 2u];
        let a = vec2<f32>(bitcast<f32>({{P}}_tables[q + 4u]), bitcast<f32>({{P}}_tables[q + 5u]));
        let b = vec2<f32>(bitcast<f32>({{P}}_tables[q + 6u]), bitcast<f32>({{P}}_tables[q + 7u]));
        if (ic == {{P}}_NONE) {
            let ab = b - a;
            let l2 = dot(ab, ab);
            var t = 0.0;
            if (l2 > 0.0) {
                t = clamp(dot(p - a, ab) / l2, 0.0, 1.0);
            }
            let dd = a + ab * t - p;
            let dist = dot(dd, dd);
            if (dist < edge_dist) {
                edge_dist = dist;
                edge_idx = vec3<u32>(ia, ib, 0u);
                edge_w = vec3<f32>(1.0 - t, t, 0.0);
            }
        } else {
            let cc = vec2<f32>(bitcast<f32>({{P}}_tables[q + 8u]), bitcast<f32>({{P}}_tables[q + 9u]));
            let ba = b - a;
            let ca = cc - a;
            let det = ba.x * ca.y - ba.y * ca.x;
            if (abs(det) < 1e-12) {
                continue;
            }
            let pa = p - a;
            let wb = (pa.x * ca.y - pa.y * ca.x) / det;
            let wc = (ba.x * pa.y - ba.y * pa.x) / det;
            let wa = 1.0 - wb - wc;
            let m = min(wa, min(wb, wc));
            if (m > best_min) {
                best_min = m;
                best_tri = vec3<u32>(ia, ib, ic);
                best_w = vec3<f32>(wa, wb, wc);
            }
        }
    }
    if (best_min < -1e-5 && edge_dist < 1e30) {
        out.idx = edge_idx;
        out.w = edge_w;
        return out;
    }
    let w = max(best_w, vec3<f32>(0.0, 0.0, 0.0));
    out.idx = best_tri;
    out.w = w / max(w.x + w.y + w.z, 1e-30);
    return out;
}

fn {{P}}_texel(uv: vec2<f32>) -> u32 {
    let w = {{P}}_params.width;
    let h = {{P}}_params.height;
    let f = uv - floor(uv);
    let x = min(u32(f.x * f32(w)), w - 1u);
    let y = min(u32(f.y * f32(h)), h - 1u);
    return y * w + x;
}

// ---- per channel ----
fn {{P}}_value_{{C}}(t: u32, taps: {{P}}_Taps) -> f32 {
    let k = {{P}}_params.k_{{C}};
    let s0 = t * k;
    let a = taps.r0 * k;
    let b = taps.r1 * k;
    let c = taps.r2 * k;
    var acc = 0.0;
    for (var q = 0u; q < k; q = q + 1u) {
        let row = taps.w0.x * {{P}}_u_{{C}}[a.x + q] + taps.w0.y * {{P}}_u_{{C}}[a.y + q] + taps.w0.z * {{P}}_u_{{C}}[a.z + q]
            + taps.w1.x * {{P}}_u_{{C}}[b.x + q] + taps.w1.y * {{P}}_u_{{C}}[b.y + q] + taps.w1.z * {{P}}_u_{{C}}[b.z + q]
            + taps.w2.x * {{P}}_u_{{C}}[c.x + q] + taps.w2.y * {{P}}_u_{{C}}[c.y + q] + taps.w2.z * {{P}}_u_{{C}}[c.z + q];
        acc = acc + row * {{P}}_sxv_{{C}}[s0 + q];
    }
    return acc;
}
// ---- end per channel ----

fn {{P}}_channels(uv: vec2<f32>, view: vec3<f32>, light: vec3<f32>) -> vec3<f32> {
    let v = normalize(vec3<f32>(view.xy, max(view.z, 0.0)));
    let wv = {{P}}_weights(0u, v);
    let wl = {{P}}_weights(1u, normalize(light));
    // The 3 x 3 rows (view i: r_i, light j: component j) and their weights.
    let n = {{P}}_params.lights;
    var taps: {{P}}_Taps;
    taps.r0 = vec3<u32>(wv.idx.x * n) + wl.idx;
    taps.r1 = vec3<u32>(wv.idx.y * n) + wl.idx;
    taps.r2 = vec3<u32>(wv.idx.z * n) + wl.idx;
    taps.w0 = wv.w.x * wl.w;
    taps.w1 = wv.w.y * wl.w;
    taps.w2 = wv.w.z * wl.w;
    let t = {{P}}_texel(uv);
    return vec3<f32>({{P}}_value_y(t, taps), {{P}}_value_u(t, taps), {{P}}_value_v(t, taps));
}

fn {{P}}_rgb(uv: vec2<f32>, view: vec3<f32>, light: vec3<f32>) -> vec3<f32> {
    if (light.z <= 0.0) {
        return vec3<f32>(0.0, 0.0, 0.0);
    }
    let c = {{P}}_channels(uv, view, light);
    if ({{P}}_params.model != 11u) {
        return c;
    }
    let y = exp(c.x) - {{P}}_EPS;
    let u = c.y * y + {{P}}_EPS;
    let v = c.z * y + {{P}}_EPS;
    return vec3<f32>(y + {{P}}_KR_V * v, y - {{P}}_KG_U * u - {{P}}_KG_V * v, y + {{P}}_KB_U * u);
}
