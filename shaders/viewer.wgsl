// The viewer example's shader (examples/viewer/): compiled after the surface library
// (src/gpu/surface.rs, `library(1, "btf")`), which owns the material at group 1.
//
// Two passes, each a full-screen triangle:
// - fs_scene: a camera ray per pixel hits the plane (z = 0, |x|, |y| <= 1, the texture
//   once: u = (x + 1) / 2, v = (1 - y) / 2) or the unit sphere (u = tiles.x phi / 2 pi,
//   v = tiles.y theta / pi); the pixel's own view and light directions, in the surface's
//   local frame (x along u, y against v, z the normal), go to btf_rgb. Out: linear RGB,
//   alpha 1 on the object and 0 on the background (rgba32float).
// - fs_composite: the channel view (RGB, Y, U/Y, V/Y, error against a second scene
//   image), exposure, sRGB encoding, and the text overlay, to the window or a screenshot.

struct Scene {
    eye: vec4<f32>,
    right: vec4<f32>,
    up: vec4<f32>,
    forward: vec4<f32>,
    // Towards the light (world), w unused.
    light: vec4<f32>,
    // Width, height (pixels), tan(fov / 2), 0.
    size: vec4<f32>,
    // Shape (0 plane, 1 sphere), 3 pads.
    shape: vec4<u32>,
    // Texture repeats on the sphere (u, v), 2 pads.
    tiles: vec4<f32>,
};

struct Composite {
    // Channel view: 0 RGB, 1 Y, 2 U/Y, 3 V/Y, 4 error; 1 when the target encodes sRGB
    // itself; overlay width and height (pixels).
    mode: vec4<u32>,
    // Exposure, error full scale, chroma full scale, 0.
    scale: vec4<f32>,
    // Overlay origin (pixels), 2 pads.
    origin: vec4<f32>,
};

@group(0) @binding(0) var<uniform> scene: Scene;
@group(0) @binding(1) var<uniform> comp: Composite;
@group(0) @binding(2) var hdr_a: texture_2d<f32>;
@group(0) @binding(3) var hdr_b: texture_2d<f32>;
@group(0) @binding(4) var overlay: texture_2d<f32>;

const PI: f32 = 3.14159265358979;

@vertex
fn vs_main(@builtin(vertex_index) i: u32) -> @builtin(position) vec4<f32> {
    let x = f32(i32(i & 1u) * 4 - 1);
    let y = f32(i32(i & 2u) * 2 - 1);
    return vec4<f32>(x, y, 0.0, 1.0);
}

@fragment
fn fs_scene(@builtin(position) pos: vec4<f32>) -> @location(0) vec4<f32> {
    let w = scene.size.x;
    let h = scene.size.y;
    let t = scene.size.z;
    let ndc = vec2<f32>(pos.x / w * 2.0 - 1.0, 1.0 - pos.y / h * 2.0);
    let dir = normalize(scene.forward.xyz + ndc.x * t * (w / h) * scene.right.xyz + ndc.y * t * scene.up.xyz);
    let eye = scene.eye.xyz;
    var p: vec3<f32>;
    var uv: vec2<f32>;
    var tu: vec3<f32>;
    var tv: vec3<f32>;
    var n: vec3<f32>;
    if (scene.shape.x == 0u) {
        if (dir.z >= 0.0) {
            return vec4<f32>(0.0, 0.0, 0.0, 0.0);
        }
        p = eye + dir * (-eye.z / dir.z);
        if (abs(p.x) > 1.0 || abs(p.y) > 1.0) {
            return vec4<f32>(0.0, 0.0, 0.0, 0.0);
        }
        uv = vec2<f32>((p.x + 1.0) * 0.5, (1.0 - p.y) * 0.5);
        tu = vec3<f32>(1.0, 0.0, 0.0);
        tv = vec3<f32>(0.0, 1.0, 0.0);
        n = vec3<f32>(0.0, 0.0, 1.0);
    } else {
        let b = dot(eye, dir);
        let c = dot(eye, eye) - 1.0;
        let disc = b * b - c;
        if (disc < 0.0) {
            return vec4<f32>(0.0, 0.0, 0.0, 0.0);
        }
        p = eye + dir * (-b - sqrt(disc));
        n = normalize(p);
        var phi = atan2(n.y, n.x);
        if (phi < 0.0) {
            phi = phi + 2.0 * PI;
        }
        let theta = acos(clamp(n.z, -1.0, 1.0));
        uv = vec2<f32>(phi / (2.0 * PI) * scene.tiles.x, theta / PI * scene.tiles.y);
        tu = vec3<f32>(-sin(phi), cos(phi), 0.0);
        tv = cross(n, tu);
    }
    let view = -dir;
    let l = scene.light.xyz;
    let v_local = vec3<f32>(dot(view, tu), dot(view, tv), dot(view, n));
    let l_local = vec3<f32>(dot(l, tu), dot(l, tv), dot(l, n));
    return vec4<f32>(btf_rgb(uv, v_local, l_local), 1.0);
}

// sRGB transfer of a linear value in [0, 1] (src/formats/image.rs, srgb_encode).
fn srgb(x: vec3<f32>) -> vec3<f32> {
    let c = clamp(x, vec3<f32>(0.0), vec3<f32>(1.0));
    return select(1.055 * pow(c, vec3<f32>(1.0 / 2.4)) - 0.055, 12.92 * c, c <= vec3<f32>(0.0031308));
}

fn srgb_to_linear(x: vec3<f32>) -> vec3<f32> {
    return select(pow((x + 0.055) / 1.055, vec3<f32>(2.4)), x / 12.92, x <= vec3<f32>(0.04045));
}

// Luminance and chroma of the readers' YUV matrix (src/color.rs, rgb_to_yuv).
fn yuv(c: vec3<f32>) -> vec3<f32> {
    let a = 0.39465 / 2.03211;
    let k = 0.5806 / 1.13983;
    let y = (c.g + a * c.b + k * c.r) / (1.0 + a + k);
    return vec3<f32>(y, (c.b - y) / 2.03211, (c.r - y) / 1.13983);
}

// Viridis (polynomial fit), t in [0, 1], sRGB.
fn viridis(t: f32) -> vec3<f32> {
    let c0 = vec3<f32>(0.2777273272234177, 0.005407344544966578, 0.3340998053353061);
    let c1 = vec3<f32>(0.1050930431085774, 1.404613529898575, 1.384590162594685);
    let c2 = vec3<f32>(-0.3308618287255563, 0.214847559468213, 0.09509516302823659);
    let c3 = vec3<f32>(-4.634230498983486, -5.799100973351585, -19.33244095627987);
    let c4 = vec3<f32>(6.228269936347081, 14.17993336680509, 56.69055260068105);
    let c5 = vec3<f32>(4.776384997670288, -13.74514537774601, -65.35303263337234);
    let c6 = vec3<f32>(-5.435455855934631, 4.645852612178535, 26.3124352495832);
    return clamp(c0 + t * (c1 + t * (c2 + t * (c3 + t * (c4 + t * (c5 + t * c6))))), vec3<f32>(0.0), vec3<f32>(1.0));
}

// Blue (-1), light grey (0), red (+1), sRGB.
fn diverging(t: f32) -> vec3<f32> {
    let s = clamp(t, -1.0, 1.0);
    let mid = vec3<f32>(0.87, 0.87, 0.87);
    if (s < 0.0) {
        return mix(mid, vec3<f32>(0.23, 0.30, 0.75), -s);
    }
    return mix(mid, vec3<f32>(0.71, 0.02, 0.15), s);
}

@fragment
fn fs_composite(@builtin(position) pos: vec4<f32>) -> @location(0) vec4<f32> {
    let px = vec2<i32>(pos.xy);
    let a = textureLoad(hdr_a, px, 0);
    let exposure = comp.scale.x;
    // The background: a dark vertical gradient.
    var col = vec3<f32>(0.16, 0.17, 0.19) - 0.06 * pos.y / f32(textureDimensions(hdr_a).y);
    if (a.w > 0.0) {
        let mode = comp.mode.x;
        if (mode == 0u) {
            col = srgb(a.rgb * exposure);
        } else if (mode == 1u) {
            col = srgb(vec3<f32>(yuv(a.rgb).x * exposure));
        } else if (mode == 2u || mode == 3u) {
            let c = yuv(a.rgb);
            let ratio = select(c.z, c.y, mode == 2u) / max(c.x, 1e-6);
            col = diverging(ratio / comp.scale.z);
        } else {
            let b = textureLoad(hdr_b, px, 0);
            let e = abs(yuv(a.rgb).x - yuv(b.rgb).x) * exposure / comp.scale.y;
            col = viridis(clamp(e, 0.0, 1.0));
        }
    }
    // The overlay: white text on a darkened box.
    let o = px - vec2<i32>(comp.origin.xy);
    let osize = vec2<i32>(comp.mode.zw);
    if (all(o >= vec2<i32>(0, 0)) && all(o < osize)) {
        let cover = textureLoad(overlay, o, 0).r;
        col = mix(col * 0.35, vec3<f32>(1.0, 1.0, 1.0), cover);
    }
    if (comp.mode.y == 1u) {
        col = srgb_to_linear(col);
    }
    return vec4<f32>(col, 1.0);
}
