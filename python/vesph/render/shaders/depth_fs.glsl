#version 330 core
// Depth pass: ray-sphere hit per pixel -> linear eye depth and the true gl_FragDepth.
in vec3 v_center;
in vec3 v_ray;
uniform mat4 proj;
uniform float radius;
uniform bool clip_solid;       // hide what lies behind the obstacles
uniform sampler2D solid_depth; // their linear eye depth, 0 = none there
out float out_depth;     // linear eye depth of the sphere's front surface (> 0)

void main() {
    vec3 dir = normalize(v_ray);
    // Ray t*dir meets the sphere |x - c| = r at t = dir.c - sqrt(r^2 - |c - (dir.c) dir|^2);
    // the squared miss distance is computed directly, not as a difference of large squares.
    float b = dot(dir, v_center);
    vec3 miss = v_center - b * dir;
    float disc = radius * radius - dot(miss, miss);
    if (disc < 0.0) discard;
    vec3 p = (b - sqrt(disc)) * dir;
    out_depth = -p.z;
    if (clip_solid) {
        float solid = texelFetch(solid_depth, ivec2(gl_FragCoord.xy), 0).r;
        if (solid > 0.0 && out_depth >= solid) discard;
    }
    vec4 clip = proj * vec4(p, 1.0);
    gl_FragDepth = 0.5 * (clip.z / clip.w) + 0.5;
}
