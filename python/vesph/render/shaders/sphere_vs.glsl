#version 330 core
// Sphere impostors: one camera-facing quad per particle (instanced, 4 vertices).
in vec3 in_center;       // world-space particle centre (per instance)
uniform mat4 view;
uniform mat4 proj;
uniform float radius;    // sphere radius, world units
out vec3 v_center;       // eye-space centre
out vec3 v_ray;          // eye-space point on the quad (the ray from the eye passes through it)

void main() {
    vec2 corner = vec2(float(gl_VertexID & 1), float(gl_VertexID >> 1)) * 2.0 - 1.0;
    vec3 c = (view * vec4(in_center, 1.0)).xyz;
    float d = length(c);
    // Quad through the centre, perpendicular to the eye->centre ray. It covers the
    // sphere's silhouette exactly when its half size is r d / sqrt(d^2 - r^2).
    vec3 w = c / d;
    vec3 u = normalize(cross(w, abs(w.y) < 0.99 ? vec3(0.0, 1.0, 0.0) : vec3(1.0, 0.0, 0.0)));
    vec3 v = cross(u, w);
    float s = radius * d * inversesqrt(max(d * d - radius * radius, 1e-20));
    vec3 p = c + (corner.x * u + corner.y * v) * s;
    v_center = c;
    v_ray = p;
    // Cull spheres around or behind the eye (clip space w < 0 for the whole quad).
    gl_Position = d > radius ? proj * vec4(p, 1.0) : vec4(0.0, 0.0, 2.0, -1.0);
}
