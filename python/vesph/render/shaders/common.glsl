// Shared by the sky, box and composite passes: the procedural environment.
uniform vec3 sky_top;      // colour straight up
uniform vec3 sky_horizon;  // colour at the horizon
uniform vec3 ground;       // colour seen below the horizon (reflections)

// Sky gradient for a world-space direction (z up).
vec3 environment(vec3 dir) {
    float e = dir.z;
    if (e < 0.0) return mix(sky_horizon, ground, smoothstep(0.0, 0.15, -e));
    return mix(sky_horizon, sky_top, pow(e, 0.6));
}
