// Forward renderer with ground-truth outputs. Colour: Blinn-Phong with directional lights and
// ambient, procedural patterns in world space, gamma 2.2. Ground truth: packed
// (instance << 16 | part) ids, canonical surface coordinate and metric depth along the axis.

struct Globals {
    view_proj: mat4x4<f32>,
    cam_pos: vec4<f32>,
    cam_fwd: vec4<f32>,
    ambient: vec4<f32>,
    light_dir: array<vec4<f32>, 4>,
    light_col: array<vec4<f32>, 4>,
    counts: vec4<u32>,
};
@group(0) @binding(0) var<uniform> g: Globals;

struct VIn {
    @location(0) pos: vec3<f32>,
    @location(1) normal: vec3<f32>,
    @location(2) surf: vec3<f32>,
    @location(3) m0: vec4<f32>,
    @location(4) m1: vec4<f32>,
    @location(5) m2: vec4<f32>,
    @location(6) m3: vec4<f32>,
    @location(7) color: vec4<f32>,
    @location(8) color2: vec4<f32>,
    @location(9) pattern: vec4<f32>,
    @location(10) ids: u32,
};

struct VOut {
    @builtin(position) clip: vec4<f32>,
    @location(0) world: vec3<f32>,
    @location(1) normal: vec3<f32>,
    @location(2) surf: vec3<f32>,
    @location(3) @interpolate(flat) color: vec4<f32>,
    @location(4) @interpolate(flat) color2: vec4<f32>,
    @location(5) @interpolate(flat) pattern: vec4<f32>,
    @location(6) @interpolate(flat) ids: u32,
};

@vertex
fn vs_main(v: VIn) -> VOut {
    let model = mat4x4<f32>(v.m0, v.m1, v.m2, v.m3);
    let world = model * vec4<f32>(v.pos, 1.0);
    var o: VOut;
    o.clip = g.view_proj * world;
    o.world = world.xyz;
    o.normal = (model * vec4<f32>(v.normal, 0.0)).xyz;
    o.surf = v.surf;
    o.color = v.color;
    o.color2 = v.color2;
    o.pattern = v.pattern;
    o.ids = v.ids;
    return o;
}

fn hash2(p: vec2<f32>) -> f32 {
    let q = fract(p * vec2<f32>(0.1031, 0.1030));
    let r = q + dot(q, q.yx + 33.33);
    return fract((r.x + r.y) * r.x);
}

// 2-D value noise on a plane skewed through 3-D space: 4 hashes a pixel instead of 8, which
// matters on software rasterisers; tables and walls still get a non-repeating texture.
fn value_noise(p3: vec3<f32>) -> f32 {
    let p = vec2<f32>(p3.x + 0.61 * p3.z, p3.y + 0.37 * p3.z);
    let i = floor(p);
    let f = fract(p);
    let u = f * f * (3.0 - 2.0 * f);
    return mix(mix(hash2(i), hash2(i + vec2<f32>(1.0, 0.0)), u.x),
               mix(hash2(i + vec2<f32>(0.0, 1.0)), hash2(i + vec2<f32>(1.0, 1.0)), u.x), u.y);
}

fn albedo(o: VOut) -> vec3<f32> {
    let kind = u32(o.pattern.x + 0.5);
    let p = o.world * o.pattern.y;
    var t = 0.0;
    if (kind == 1u) {
        let c = floor(p);
        t = f32((i32(c.x) + i32(c.y) + i32(c.z)) & 1);
    } else if (kind == 2u) {
        t = f32(i32(floor(p.x + p.y)) & 1);
    } else if (kind == 3u) {
        t = value_noise(p);
    }
    return mix(o.color.rgb, o.color2.rgb, t);
}

fn shade(o: VOut) -> vec4<f32> {
    let base = albedo(o);
    let n = normalize(o.normal);
    let view = normalize(g.cam_pos.xyz - o.world);
    var c = g.ambient.rgb * base;
    for (var i = 0u; i < g.counts.x; i = i + 1u) {
        let l = -normalize(g.light_dir[i].xyz);
        let radiance = g.light_col[i].rgb;
        let diff = max(dot(n, l), 0.0);
        let h = normalize(l + view);
        let spec = select(0.0, pow(max(dot(n, h), 0.0), o.color2.w), diff > 0.0);
        c = c + radiance * (diff * base + spec * o.color.w);
    }
    return vec4<f32>(pow(clamp(c, vec3<f32>(0.0), vec3<f32>(1.0)), vec3<f32>(1.0 / 2.2)), 1.0);
}

@fragment
fn fs_rgb(o: VOut) -> @location(0) vec4<f32> {
    return shade(o);
}

struct FullOut {
    @location(0) color: vec4<f32>,
    @location(1) ids: u32,
    @location(2) geo: vec4<u32>,
};

// Metric depth along the optical axis; one function, so every pass writes the same bits.
fn axis_depth(o: VOut) -> f32 {
    return dot(o.world - g.cam_pos.xyz, g.cam_fwd.xyz);
}

@fragment
fn fs_full(o: VOut) -> FullOut {
    var out: FullOut;
    out.color = shade(o);
    out.ids = o.ids;
    out.geo = bitcast<vec4<u32>>(vec4<f32>(o.surf, axis_depth(o)));
    return out;
}

// Depth alone, no shading: what the exact-track oracle reads of a later frame. Shading is
// about half of a frame's time on a software rasteriser.
@fragment
fn fs_depth(o: VOut) -> @location(0) u32 {
    return bitcast<u32>(axis_depth(o));
}

struct RgbDepthOut {
    @location(0) color: vec4<f32>,
    @location(1) depth: u32,
};

// Colour and depth, no ids or surface coordinates: a depth camera's frame.
@fragment
fn fs_rgb_depth(o: VOut) -> RgbDepthOut {
    var out: RgbDepthOut;
    out.color = shade(o);
    out.depth = bitcast<u32>(axis_depth(o));
    return out;
}
