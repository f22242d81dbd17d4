#version 330 core
// Depth smoothing, one direction of a separable bilateral filter (van der Laan et al. 2009).
// The spatial radius is a world-space length, so the filter follows the particles' size on
// screen; the range weight keeps depth discontinuities (silhouettes, one part of the fluid
// in front of another).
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
    ivec2 hi = textureSize(depth_tex, 0) - 1;
    float sum = d;
    float wsum = 1.0;
    for (int i = 1; i <= n; ++i) {
        float a = texelFetch(depth_tex, clamp(px + i * direction, ivec2(0), hi), 0).r;
        float b = texelFetch(depth_tex, clamp(px - i * direction, ivec2(0), hi), 0).r;
        if (a <= 0.0 && b <= 0.0) break;  // past the silhouette on both sides
        // Near a silhouette one side is background: mirror the other side through the
        // centre (2d - s), so the filter keeps the local slope instead of pulling the
        // edge towards the interior (the streaks of a one-sided 1D filter).
        a = a > 0.0 ? a : 2.0 * d - b;
        b = b > 0.0 ? b : 2.0 * d - a;
        float ws = exp(-float(i * i) * spatial);
        float wa = ws * exp(-(a - d) * (a - d) * range);
        float wb = ws * exp(-(b - d) * (b - d) * range);
        sum += a * wa + b * wb;
        wsum += wa + wb;
    }
    out_depth = sum / wsum;
}
