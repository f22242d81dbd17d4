#version 330 core
// Background at infinite depth: a vertical gradient from the horizon colour at the bottom
// of the image to the sky colour at the top (a studio backdrop; reflections use environment()).
#include "common.glsl"
in vec2 v_uv;
layout(location = 0) out vec4 out_color;
layout(location = 1) out float out_depth;  // linear eye depth

void main() {
    out_color = vec4(mix(sky_horizon, sky_top, smoothstep(0.0, 1.0, v_uv.y)), 1.0);
    out_depth = 1e30;
}
