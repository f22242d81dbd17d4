#version 330 core
// Thickness pass (additive blending): the chord each sphere cuts along the pixel's ray.
in vec3 v_center;
in vec3 v_ray;
uniform float radius;
uniform float volume_scale;  // dp^3 / (4/3 pi r^3): sum of chords -> fluid thickness
uniform sampler2D depth_tex;  // the depth pass: thickness only where it found fluid
uniform int downsample;       // thickness pixels are this many depth pixels wide
uniform bool clip_solid;      // count only the fluid in front of the obstacles
uniform sampler2D solid_depth; // their linear eye depth (full size), 0 = none there
out float out_thickness;

void main() {
    // The thickness spheres are larger than the depth spheres: none outside the surface.
    if (texelFetch(depth_tex, ivec2(gl_FragCoord.xy) * downsample, 0).r <= 0.0) discard;
    vec3 dir = normalize(v_ray);
    vec3 miss = v_center - dot(dir, v_center) * dir;
    float disc = radius * radius - dot(miss, miss);
    if (disc < 0.0) discard;
    // Chord length 2 sqrt(r^2 - miss^2).
    float chord = 2.0 * sqrt(disc);
    if (clip_solid) {
        // Only the part of the chord in front of an obstacle: the ray meets the sphere at
        // t0 = dir.c - chord / 2 and the obstacle at eye depth s, t = s / -dir.z.
        float solid = texelFetch(solid_depth, ivec2(gl_FragCoord.xy) * downsample, 0).r;
        if (solid > 0.0) {
            float t0 = dot(dir, v_center) - 0.5 * chord;
            chord = clamp(solid / -dir.z - t0, 0.0, chord);
        }
    }
    out_thickness = chord * volume_scale;
}
