//! The measurement behind writing the PLY reader here instead of using `ply-rs-bw`: both
//! parse the same 1M-vertex binary ScanNet-layout PLY from memory.
//! `cargo run --profile fast -p mogras-geom --example ply_crate_compare`

use std::hint::black_box;
use std::time::Instant;

fn main() {
    let side = 1000;
    let mut m = geom::shapes::grid(10.0, 10.0, 0.0, side, side);
    m.uvs = None;
    m.colors = Some(vec![[10, 20, 30, 255]; m.vertex_count()]);
    let bytes = geom::ply::write_ply_bytes_with(&m, geom::ply::PlyLayout::ScanNetMesh).expect("valid mesh");
    let mut own = Vec::new();
    let mut crate_times = Vec::new();
    for _ in 0..3 {
        let t = Instant::now();
        black_box(geom::ply::read_ply_bytes(&bytes, "bench.ply").expect("reads"));
        own.push(t.elapsed().as_secs_f64());
        let t = Instant::now();
        let parser = ply_rs_bw::parser::Parser::<ply_rs_bw::ply::DefaultElement>::new();
        let ply = parser.read_ply(&mut &bytes[..]).expect("ply-rs-bw reads it");
        // Convert to the same arrays, as a user of the crate must.
        let verts = &ply.payload["vertex"];
        let mut positions = Vec::with_capacity(verts.len());
        for v in verts {
            let f = |k: &str| match v.get(k) {
                Some(ply_rs_bw::ply::Property::Float(x)) => *x,
                _ => 0.0,
            };
            positions.push([f("x"), f("y"), f("z")]);
        }
        black_box(positions);
        crate_times.push(t.elapsed().as_secs_f64());
    }
    let best = |v: &[f64]| v.iter().copied().fold(f64::INFINITY, f64::min);
    println!(
        "ply_crate_compare: {} vertices, {} triangles, binary LE (float x,y,z; uchar rgba; list uchar int), best of 3: geom {:.3} s, ply-rs-bw 4 (DefaultElement) {:.3} s",
        m.vertex_count(),
        m.triangle_count(),
        best(&own),
        best(&crate_times)
    );
}
