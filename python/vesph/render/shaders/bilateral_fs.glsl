#version 330 core
// Depth smoothing, one direction of a separable bilateral filter (van der Laan et al. 2009).
// The spatial radius is a world-space length, so the filter scales with the particles on
// screen; the range weight keeps depth discontinuities (silhouettes, overlapping parts).
in vec2 v_uv;
uniform sampler2D depth_tex;   // linear eye depth, 0 = no fluid
uniform ivec2 direction;       // (1, 0) or (0, 1)
uniform float proj_scale;      // pixels per world unit at eye depth 1
uniform float world_radius;    // filter radius, world units
uniform float depth_sigma;     // range sigma, world units
uniform int max_radius_px;
out float out_depth;

void main() {
    ivec2 px = ivec2(gl_FragCoord.xy);
    float d = texelFetch(depth_tex, px, 0).r;
    if (d <= 0.0) { out_depth = 0.0; return; }
    float r_px = min(world_radius * proj_scale / d, float(max_radius_px));
    int n = int(ceil(r_px));
    // Gaussian with sigma = r/2: exp(-i^2 / (2 sigma^2)) = exp(-2 i^2 / r^2).
    float spatial = 2.0 / max(r_px * r_px, 1.0);
    float range = 1.0 / (depth_sigma * depth_sigma);
    ivec2 size = textureSize(depth_tex, 0);
    float sum = 0.0;
    float wsum = 0.0;
    for (int i = -n; i <= n; ++i) {
        ivec2 q = clamp(px + i * direction, ivec2(0), size - 1);
        float s = texelFetch(depth_tex, q, 0).r;
        if (s <= 0.0) continue;
        float dz = s - d;
        float w = exp(-float(i * i) * spatial - dz * dz * range);
        sum += s * w;
        wsum += w;
    }
    out_depth = sum / wsum;
}
