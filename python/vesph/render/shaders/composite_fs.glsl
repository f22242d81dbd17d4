#version 330 core
// Composite: fluid surface over the scene (seed Eq. 11, van der Laan et al. 2009):
//   colour = (1 - F) a + F b + k_s (n.h)^alpha
// a = refracted scene colour attenuated by the thickness (Beer-Lambert) over the fluid colour,
// b = reflected environment colour, F = Schlick's Fresnel term.
#include "common.glsl"
#include "surface.glsl"
in vec2 v_uv;
uniform sampler2D scene_color;   // sky, floor, walls and obstacles
uniform sampler2D scene_depth;   // their linear eye depth
uniform sampler2D fluid_depth;   // smoothed linear eye depth of the fluid, 0 = none
uniform sampler2D thickness_tex; // fluid thickness along each ray, world units
uniform bool clip_solid;         // there are obstacles:
uniform sampler2D solid_depth;   // their linear eye depth, 0 = none there
uniform mat3 view_to_world;      // camera rotation
uniform vec3 light_dir;          // world-space direction towards the light
uniform vec3 fluid_color;        // colour of thick fluid (scattered light)
uniform vec3 absorption;         // Beer-Lambert coefficients, 1 / world unit, per channel
uniform float fresnel_f0;        // reflectance at normal incidence
uniform float refraction;        // screen-space shift of the background, fraction of the view
uniform float refraction_depth;  // thickness at which the shift is full, world units
uniform float specular;          // k_s
uniform float shininess;         // alpha
uniform float ambient;
out vec4 out_color;

void main() {
    ivec2 px = ivec2(gl_FragCoord.xy);
    vec2 size = vec2(textureSize(fluid_depth, 0));
    vec3 background = texelFetch(scene_color, px, 0).rgb;
    float d = texelFetch(fluid_depth, px, 0).r;
    if (d <= 0.0 || d >= texelFetch(scene_depth, px, 0).r) {
        out_color = vec4(background, 1.0);
        return;
    }
    vec3 p = eye_point(px, d, size);
    vec3 n = surface_normal(fluid_depth, px, p, size);
    vec3 v = normalize(-p);
    vec3 n_world = view_to_world * n;
    vec3 l = normalize(light_dir);

    float thickness = texture(thickness_tex, v_uv).r;
    // Beer-Lambert: the fraction of background light that crosses the fluid.
    vec3 transmitted = exp(-absorption * thickness);
    // Refraction: the background seen through the fluid, shifted along the normal.
    vec2 shift = n.xy * refraction * min(thickness / refraction_depth, 1.0);
    vec3 behind = texture(scene_color, v_uv - shift).rgb;
    if (clip_solid) {
        // An obstacle in front of the fluid is not seen through it: where one is among the
        // four texels of that (bilinear) sample, the pixel's own background instead.
        ivec2 q = ivec2(floor((v_uv - shift) * size - 0.5));
        for (int i = 0; i < 4; ++i) {
            ivec2 t = clamp(q + ivec2(i & 1, i >> 1), ivec2(0), ivec2(size) - 1);
            float solid = texelFetch(solid_depth, t, 0).r;
            if (solid > 0.0 && solid < d) behind = background;
        }
    }
    // Light scattered by the fluid body (half-Lambert, like the floor).
    vec3 body = fluid_color * (ambient + (1.0 - ambient) * (0.5 + 0.5 * dot(n_world, l)));
    vec3 a = mix(body, behind, transmitted);
    vec3 b = environment(reflect(-(view_to_world * v), n_world));
    // Schlick: F = F0 + (1 - F0) (1 - n.v)^5.
    float F = fresnel_f0 + (1.0 - fresnel_f0) * pow(1.0 - clamp(dot(n, v), 0.0, 1.0), 5.0);
    vec3 h = normalize(l + view_to_world * v);
    float spec = specular * pow(max(dot(n_world, h), 0.0), shininess);
    out_color = vec4((1.0 - F) * a + F * b + vec3(spec), 1.0);
}
