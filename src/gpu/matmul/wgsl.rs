//! The multiply kernels' WGSL: each [`Kernel`] variant's source, generated from the
//! templates in `shaders/` with its tile sizes substituted and the register blocks
//! written out.

use super::*;

/// The tiled kernel's default: 16 x 16 invocations of 4 rows x 4 vec4 columns each (a
/// block of 64 rows x 256 texels), 8 samples per step (10 KiB of workgroup memory, within
/// the WebGPU default of 16 KiB).
pub const TILED_DEFAULT: WorkgroupTile = WorkgroupTile {
    wx: 16,
    wy: 16,
    tm4: 1,
    tn: 4,
    bk: 8,
};

/// The WGSL source of the tiled kernel: constants substituted, the accumulators and the
/// inner step generated as named variables.
pub fn tiled_source(t: WorkgroupTile) -> String {
    assert!(t.wx > 0 && t.wy > 0 && t.tm4 > 0 && t.tn > 0 && t.bk > 0);
    let mut decls = String::new();
    for q in 0..t.tm4 {
        for e in 0..4 {
            for c in 0..t.tn {
                decls += &format!("    var acc_{}_{c} = vec4<f32>(0.0);\n", 4 * q + e);
            }
        }
    }
    let mut inner = String::new();
    for c in 0..t.tn {
        inner += &format!(
            "            let b_{c} = b_tile[s * BN4 + tx + {}u];\n",
            c * t.wx
        );
    }
    for q in 0..t.tm4 {
        inner += &format!(
            "            let a_{q} = a_tile[s * BM4 + ty + {}u];\n",
            q * t.wy
        );
        for (e, comp) in ["x", "y", "z", "w"].iter().enumerate() {
            let r = 4 * q + e as u32;
            for c in 0..t.tn {
                inner += &format!(
                    "            acc_{r}_{c} = fma(vec4<f32>(a_{q}.{comp}), b_{c}, acc_{r}_{c});\n"
                );
            }
        }
    }
    let mut stores = String::new();
    for q in 0..t.tm4 {
        for e in 0..4 {
            let r = 4 * q + e;
            stores += &format!(
                "    {{\n        let row = (g0 + ty + {}u) * 4u + {e}u;\n        if (row < params.k) {{\n",
                q * t.wy
            );
            for c in 0..t.tn {
                stores += &format!(
                    "            if (c0 + tx + {0}u < params.t4) {{ dst[row * params.t4 + c0 + tx + {0}u] = acc_{r}_{c}; }}\n",
                    c * t.wx
                );
            }
            stores += "        }\n    }\n";
        }
    }
    include_str!("../../../shaders/matmul_tiled.wgsl")
        .replace("{{DECLS}}", decls.trim_end())
        .replace("{{INNER}}", inner.trim_end())
        .replace("{{STORES}}", stores.trim_end())
        .replace("{{WX}}", &t.wx.to_string())
        .replace("{{WY}}", &t.wy.to_string())
        .replace("{{TM4}}", &t.tm4.to_string())
        .replace("{{TN}}", &t.tn.to_string())
        .replace("{{BK}}", &t.bk.to_string())
        .replace("{{A_TILE}}", &(t.bk * t.wy * t.tm4).to_string())
        .replace("{{B_TILE}}", &(t.bk * t.wx * t.tn).to_string())
        .replace("{{INVOCATIONS}}", &t.invocations().to_string())
}

/// The WGSL source of a kernel.
pub(crate) fn kernel_source(k: Kernel) -> String {
    match k {
        Kernel::Register(t) => source(t),
        Kernel::Workgroup(w) => tiled_source(w),
        Kernel::Texture { tile, subgroup } => texture_source(tile, subgroup),
    }
}

/// The WGSL source for a tile: constants substituted and the R x C block unrolled into
/// named accumulators (WGSL has no register arrays; a private array would live in memory).
pub fn source(tile: RegisterTile) -> String {
    register_blocks(
        include_str!("../../../shaders/matmul.wgsl"),
        tile,
        &|o, ci| format!("b[bb + {o}u * params.t4 + col_{ci}]"),
        &|o, q| RowLoad::Own(format!("a[ab + {o}u * params.k4 + min(g0 + {q}u, last_g)]")),
    )
}

/// The WGSL source of the texture kernel for a tile, A shared through the subgroup or not.
pub fn texture_source(tile: RegisterTile, subgroup: bool) -> String {
    let wg = tile.workgroup;
    let fetch_a = move |o: u32, q: u32| {
        if subgroup {
            // Invocation i fetches row group g0 + h * WG + i; group q is then broadcast
            // from invocation q % WG of fetch h = q / WG.
            RowLoad::Shared {
                fetch: (q % wg == 0).then(|| {
                    format!(
                        "fetch_a(ab + {o}u * params.k4 + min(g0 + {}u + sid, last_g))",
                        q
                    )
                }),
                name: format!("aw_{}_{o}", q / wg),
                lane: q % wg,
            }
        } else {
            RowLoad::Own(format!(
                "fetch_a(ab + {o}u * params.k4 + min(g0 + {q}u, last_g))"
            ))
        }
    };
    register_blocks(
        include_str!("../../../shaders/matmul_texture.wgsl"),
        tile,
        &|o, ci| format!("fetch_b(bb + {o}u * params.t4 + col_{ci})"),
        &fetch_a,
    )
    .replace("{{TEXTURE_WIDTH}}", &TEXTURE_WIDTH.to_string())
    .replace(
        "{{SUBGROUP_ID}}",
        if subgroup {
            ",\n    @builtin(subgroup_invocation_id) sid: u32"
        } else {
            ""
        },
    )
}

/// How one vec4 of A's rows (row group `q`) reaches an invocation.
pub(super) enum RowLoad {
    /// Each invocation loads it itself (the expression).
    Own(String),
    /// One invocation of the subgroup holds it in `name` (fetched by `fetch`, given at
    /// the first group of each fetch) and broadcasts it from `lane`.
    Shared {
        fetch: Option<String>,
        name: String,
        lane: u32,
    },
}

/// A register-blocked kernel from `template` (`{{DECLS}}`, `{{BODY}}`, `{{STORES}}`,
/// `{{WG}}`, `{{R}}`, `{{C}}` substituted): `load_b(o, ci)` loads vec4 column `ci` of B at
/// sample offset `o`, `load_a(o, q)` row group `q` of A.
pub(super) fn register_blocks(
    template: &str,
    tile: RegisterTile,
    load_b: &dyn Fn(u32, u32) -> String,
    load_a: &dyn Fn(u32, u32) -> RowLoad,
) -> String {
    assert!(tile.rows % 4 == 0 && tile.rows > 0 && tile.cols > 0 && tile.workgroup > 0);
    let (r, c, wg) = (tile.rows, tile.cols, tile.workgroup);
    let mut decls = String::new();
    for ci in 0..c {
        decls += &format!("    let col_{ci} = min(col0 + {}u, last_col);\n", ci * wg);
    }
    for ri in 0..r {
        for ci in 0..c {
            decls += &format!("    var acc_{ri}_{ci} = vec4<f32>(0.0);\n");
        }
    }
    // One step of the inner loop for sample offset `o` (0 for the plain loop).
    let step = |o: u32| {
        let mut body = String::new();
        for ci in 0..c {
            body += &format!("        let b_{ci}_{o} = {};\n", load_b(o, ci));
        }
        for q in 0..r / 4 {
            match load_a(o, q) {
                RowLoad::Own(e) => body += &format!("        let a_{q}_{o} = {e};\n"),
                RowLoad::Shared { fetch, name, lane } => {
                    if let Some(f) = fetch {
                        body += &format!("        let {name} = {f};\n");
                    }
                    body +=
                        &format!("        let a_{q}_{o} = subgroupBroadcast({name}, {lane}u);\n");
                }
            }
            for (e, comp) in ["x", "y", "z", "w"].iter().enumerate() {
                let ri = 4 * q + e as u32;
                for ci in 0..c {
                    body += &format!(
                        "        acc_{ri}_{ci} = fma(vec4<f32>(a_{q}_{o}.{comp}), b_{ci}_{o}, acc_{ri}_{ci});\n"
                    );
                }
            }
        }
        body
    };
    let u = tile.unroll.max(1);
    let mut body = String::new();
    if u > 1 {
        // Main loop u samples at a time, then the remainder one by one.
        let mut inner = String::new();
        for o in 0..u {
            inner += &step(o);
        }
        body += &format!(
            "    var s = 0u;\n    for (; s + {u}u <= params.n; s = s + {u}u) {{\n        let ab = s * params.k4;\n        let bb = s * params.t4;\n{inner}    }}\n    for (; s < params.n; s = s + 1u) {{\n        let ab = s * params.k4;\n        let bb = s * params.t4;\n{}    }}\n",
            step(0)
        );
    } else {
        body += &format!(
            "    for (var s = 0u; s < params.n; s = s + 1u) {{\n        let ab = s * params.k4;\n        let bb = s * params.t4;\n{}    }}\n",
            step(0)
        );
    }
    let mut stores = String::new();
    for ri in 0..r {
        stores += &format!("    if (row0 + {ri}u < params.k) {{\n");
        for ci in 0..c {
            stores += &format!(
                "        if (col0 + {}u < params.t4) {{ dst[(row0 + {ri}u) * params.t4 + col0 + {}u] = acc_{ri}_{ci}; }}\n",
                ci * wg,
                ci * wg
            );
        }
        stores += "    }\n";
    }
    template
        .replace("{{DECLS}}", decls.trim_end())
        .replace("{{BODY}}", body.trim_end())
        .replace("{{STORES}}", stores.trim_end())
        .replace("{{WG}}", &wg.to_string())
        .replace("{{R}}", &r.to_string())
        .replace("{{C}}", &c.to_string())
}
