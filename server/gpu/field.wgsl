// |B| and grad(B^2) per cell for given currents (PHYSICS.md: B is linear in the currents,
// B = sum_c I_c b_c, dB_i/dx_j = sum_c I_c g_c[i][j]; grad(B^2)_j = 2 sum_i B_i dB_i/dx_j).
// Units: b_c in mT/A and g_c in mT/(A mm) (scaled by the host), so |B| comes out in mT and
// grad(B^2) in mT^2/mm.

struct Params {
    currents: vec4<f32>,
    cells: u32,
    row: u32,
    offset: u32,
    pad: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
// 24 per cell: for each coil bx, by, g00, g01, g10, g11 (g[i][j] = dB_i/dx_j).
@group(0) @binding(1) var<storage, read> unit: array<f32>;
// Per cell: |B|, grad(B^2) x, grad(B^2) y, 0.
@group(0) @binding(2) var<storage, read_write> out_field: array<vec4<f32>>;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let cell = params.offset + gid.x + gid.y * params.row;
    if cell >= params.cells {
        return;
    }
    var b = vec2<f32>(0.0);
    var g = mat2x2<f32>(0.0, 0.0, 0.0, 0.0);
    var current = params.currents;
    for (var c = 0u; c < 4u; c++) {
        let o = cell * 24u + c * 6u;
        let i = current[c];
        b += vec2<f32>(unit[o], unit[o + 1u]) * i;
        // Column j holds dB/dx_j.
        g += mat2x2<f32>(unit[o + 2u], unit[o + 4u], unit[o + 3u], unit[o + 5u]) * i;
    }
    // (grad B^2)_j = 2 B . column j.
    let grad = 2.0 * vec2<f32>(dot(b, g[0]), dot(b, g[1]));
    out_field[cell] = vec4<f32>(length(b), grad.x, grad.y, 0.0);
}
