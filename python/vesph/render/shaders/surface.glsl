// Shared by the composite and obstacle passes: a surface seen through a depth map
// (linear eye depth per pixel, 0 = nothing there).
uniform vec2 focal;  // (P00, P11) of the projection

// Eye-space point seen through pixel px at linear depth d.
vec3 eye_point(ivec2 px, float d, vec2 size) {
    vec2 ndc = (vec2(px) + 0.5) / size * 2.0 - 1.0;
    return vec3(ndc / focal * d, -d);
}

// One-sided difference towards the neighbour with the smaller depth jump, so normals
// at silhouettes come from the surface itself, not from the step to what lies behind.
vec3 tangent(sampler2D depth, ivec2 px, ivec2 step, vec3 p, vec2 size) {
    float df = texelFetch(depth, px + step, 0).r;
    float db = texelFetch(depth, px - step, 0).r;
    vec3 fwd = df > 0.0 ? eye_point(px + step, df, size) - p : vec3(0.0);
    vec3 bwd = db > 0.0 ? p - eye_point(px - step, db, size) : vec3(0.0);
    if (df <= 0.0) return bwd;
    if (db <= 0.0) return fwd;
    return abs(fwd.z) < abs(bwd.z) ? fwd : bwd;
}

// Eye-space unit normal of the surface at pixel px (its point p), turned to the eye.
vec3 surface_normal(sampler2D depth, ivec2 px, vec3 p, vec2 size) {
    vec3 tx = tangent(depth, px, ivec2(1, 0), p, size);
    vec3 ty = tangent(depth, px, ivec2(0, 1), p, size);
    vec3 n = cross(tx, ty);
    n = dot(n, n) > 0.0 ? normalize(n) : vec3(0.0, 0.0, 1.0);
    return dot(n, normalize(-p)) < 0.0 ? -n : n;
}
