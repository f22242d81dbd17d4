#version 330 core
// Shaded floor and walls: box-filtered checkerboard, half-Lambert light.
in vec3 v_world;
in vec3 v_normal;
in float v_kind;
in float v_eye_depth;
uniform vec3 light_dir;     // world-space direction towards the light
uniform vec3 floor_a;       // checker colours of the floor
uniform vec3 floor_b;
uniform vec3 wall_color;
uniform float checker_size; // world units per checker square
uniform float ambient;
layout(location = 0) out vec4 out_color;
layout(location = 1) out float out_depth;

// Checker pattern integrated over the pixel footprint, so it does not alias
// (the box-filtered checkerboard of I. Quilez).
float checker(vec2 q) {
    vec2 w = max(fwidth(q), 1e-5);
    vec2 i = 2.0 * (abs(fract((q - 0.5 * w) * 0.5) - 0.5) - abs(fract((q + 0.5 * w) * 0.5) - 0.5)) / w;
    return 0.5 - 0.5 * i.x * i.y;
}

void main() {
    vec3 n = normalize(v_normal);
    // 2D coordinates in the plane of the face.
    vec2 q = abs(n.z) > 0.5 ? v_world.xy : (abs(n.x) > 0.5 ? v_world.yz : v_world.xz);
    float c = checker(q / checker_size);
    vec3 base = v_kind < 0.5 ? mix(floor_a, floor_b, c) : wall_color * (0.93 + 0.07 * c);
    // Half-Lambert: lit = 0.5 + 0.5 n.l, so faces turned from the light still read as surfaces.
    float lit = 0.5 + 0.5 * dot(n, normalize(light_dir));
    out_color = vec4(base * (ambient + (1.0 - ambient) * lit), 1.0);
    out_depth = v_eye_depth;
}
