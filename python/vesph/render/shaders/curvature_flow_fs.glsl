#version 330 core
// Depth smoothing by screen-space curvature flow, one explicit step (van der Laan et al. 2009,
// Eq. 3-9): z <- z + dt H, with H the mean curvature of the surface seen through the pixel.
in vec2 v_uv;
uniform sampler2D depth_tex;   // linear eye depth, 0 = no fluid
uniform vec2 focal;            // (P00, P11) of the projection
uniform float dt;              // step, in pixel footprints (explicit scheme: stable below 0.5)
uniform float max_jump;        // larger depth steps to a neighbour are edges: keep them
out float out_depth;

float z_at(ivec2 q) { return texelFetch(depth_tex, q, 0).r; }

void main() {
    ivec2 px = ivec2(gl_FragCoord.xy);
    ivec2 size = textureSize(depth_tex, 0);
    float z = z_at(px);
    out_depth = z;
    if (z <= 0.0 || any(lessThan(px, ivec2(1))) || any(greaterThanEqual(px, size - 1))) return;
    float zl = z_at(px - ivec2(1, 0)), zr = z_at(px + ivec2(1, 0));
    float zd = z_at(px - ivec2(0, 1)), zu = z_at(px + ivec2(0, 1));
    float zdl = z_at(px + ivec2(-1, -1)), zdr = z_at(px + ivec2(1, -1));
    float zul = z_at(px + ivec2(-1, 1)), zur = z_at(px + ivec2(1, 1));
    // Leave silhouettes and pixels next to the background alone (no flow across edges).
    float lo = min(min(min(zl, zr), min(zd, zu)), min(min(zdl, zdr), min(zul, zur)));
    float hi = max(max(max(zl, zr), max(zd, zu)), max(max(zdl, zdr), max(zul, zur)));
    if (lo <= 0.0 || hi - lo > max_jump) return;
    // Pixel -> view-plane scale: Cx = 2 / (W fx), Cy = 2 / (H fy).
    vec2 C = 2.0 / (vec2(size) * focal);
    float dzx = 0.5 * (zr - zl), dzy = 0.5 * (zu - zd);
    float dzxx = zr - 2.0 * z + zl, dzyy = zu - 2.0 * z + zd;
    float dzxy = 0.25 * (zur - zul - zdr + zdl);
    // D = Cy^2 zx^2 + Cx^2 zy^2 + Cx^2 Cy^2 z^2 and its derivatives.
    float D = C.y * C.y * dzx * dzx + C.x * C.x * dzy * dzy + C.x * C.x * C.y * C.y * z * z;
    float dDx = 2.0 * (C.y * C.y * dzx * dzxx + C.x * C.x * dzy * dzxy + C.x * C.x * C.y * C.y * z * dzx);
    float dDy = 2.0 * (C.y * C.y * dzx * dzxy + C.x * C.x * dzy * dzyy + C.x * C.x * C.y * C.y * z * dzy);
    float Ex = 0.5 * dzx * dDx - dzxx * D;
    float Ey = 0.5 * dzy * dDy - dzyy * D;
    // H = (Cy Ex + Cx Ey) / (2 D^(3/2)): the curvature times the pixel footprint Cx z, so
    // the step dt (Cx z) H is a fraction of a pixel's diffusion and stable for dt < 0.5.
    float H = (C.y * Ex + C.x * Ey) / (2.0 * D * sqrt(D));
    out_depth = z - dt * C.x * z * H;  // minus: z here is positive depth, the paper's is eye z
}
