#version 330 core
// Obstacles: the smoothed depth of their particles' spheres shaded as one opaque solid
// (half-Lambert like the walls, plus a Blinn-Phong highlight), written with its depth over
// the floor and walls, so the fluid passes and the composite see it as part of the scene.
#include "surface.glsl"
in vec2 v_uv;
uniform sampler2D solid_depth;    // linear eye depth of the obstacles, 0 = none
uniform mat4 proj;
uniform mat3 view_to_world;       // camera rotation
uniform vec3 light_dir;           // world-space direction towards the light
uniform vec3 obstacle_color;
uniform float obstacle_specular;  // k_s
uniform float obstacle_shininess; // alpha
uniform float ambient;
layout(location = 0) out vec4 out_color;
layout(location = 1) out float out_depth;  // linear eye depth

void main() {
    ivec2 px = ivec2(gl_FragCoord.xy);
    vec2 size = vec2(textureSize(solid_depth, 0));
    float d = texelFetch(solid_depth, px, 0).r;
    if (d <= 0.0) discard;
    vec3 p = eye_point(px, d, size);
    vec3 n_world = view_to_world * surface_normal(solid_depth, px, p, size);
    vec3 l = normalize(light_dir);
    float lit = 0.5 + 0.5 * dot(n_world, l);
    vec3 h = normalize(l + view_to_world * normalize(-p));
    float spec = obstacle_specular * pow(max(dot(n_world, h), 0.0), obstacle_shininess);
    out_color = vec4(obstacle_color * (ambient + (1.0 - ambient) * lit) + vec3(spec), 1.0);
    out_depth = d;
    vec4 clip = proj * vec4(p, 1.0);
    gl_FragDepth = 0.5 * (clip.z / clip.w) + 0.5;
}
