//! Synthetic ScanNet scenes: rooms of varied size and shape with walls, doors and windows,
//! furniture with NYU40 labels (receptacles with tops from 0.4 to 1.8 m, chairs, beds,
//! sofas) and clutter on the tops, tessellated densely like a reconstruction (a few cm
//! triangles, a few mm of noise, vertex colours). The floor carries a known warp (tilt and
//! bumps) applied to the whole scene, and the scene is stored in an unaligned frame with its
//! `axisAlignment`, as ScanNet ships it.
use glam::DVec3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr_lite::normal;
use serde::Serialize;

/// Gaussian samples without another dependency: Box-Muller over the seeded generator.
mod rand_distr_lite {
    use rand::Rng;
    pub fn normal<R: Rng>(rng: &mut R, sigma: f64) -> f64 {
        let u1: f64 = rng.random_range(1e-12..1.0);
        let u2: f64 = rng.random_range(0.0..1.0);
        sigma * (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }
}

/// NYU40 ids used here (FORMATS.md).
pub mod nyu40 {
    pub const WALL: u32 = 1;
    pub const FLOOR: u32 = 2;
    pub const CABINET: u32 = 3;
    pub const BED: u32 = 4;
    pub const CHAIR: u32 = 5;
    pub const SOFA: u32 = 6;
    pub const TABLE: u32 = 7;
    pub const DOOR: u32 = 8;
    pub const WINDOW: u32 = 9;
    pub const BOOKSHELF: u32 = 10;
    pub const COUNTER: u32 = 12;
    pub const DESK: u32 = 14;
    pub const SHELVES: u32 = 15;
    pub const PILLOW: u32 = 18;
    pub const BOOKS: u32 = 23;
    pub const REFRIGERATOR: u32 = 24;
    pub const BOX: u32 = 29;
    pub const LAMP: u32 = 35;
    pub const BAG: u32 = 37;
    pub const OTHERPROP: u32 = 40;
}

/// Raw ScanNet categories the scenes use: (raw_category, nyu40 id, nyu40 class).
pub const CATEGORIES: [(&str, u32, &str); 20] = [
    ("wall", 1, "wall"),
    ("floor", 2, "floor"),
    ("cabinet", 3, "cabinet"),
    ("bed", 4, "bed"),
    ("chair", 5, "chair"),
    ("couch", 6, "sofa"),
    ("table", 7, "table"),
    ("coffee table", 7, "table"),
    ("door", 8, "door"),
    ("window", 9, "window"),
    ("bookshelf", 10, "bookshelf"),
    ("kitchen counter", 12, "counter"),
    ("desk", 14, "desk"),
    ("shelf", 15, "shelves"),
    ("pillow", 18, "pillow"),
    ("books", 23, "books"),
    ("refrigerator", 24, "refridgerator"),
    ("box", 29, "box"),
    ("lamp", 35, "lamp"),
    ("bag", 37, "bag"),
];

fn nyu_of(raw: &str) -> u32 {
    CATEGORIES.iter().find(|c| c.0 == raw).map(|c| c.1).unwrap_or(nyu40::OTHERPROP)
}

/// `scannetv2-labels.combined.tsv` with the real column layout.
pub fn labels_tsv() -> String {
    let mut s = String::from("id\traw_category\tcategory\tcount\tnyu40id\teigen13id\tnyuClass\tnyu40class\teigen13class\tModelNet40\tModelNet\tShapeNetCore55\tsynsetoffset\twnsynsetid\twnsynsetkey\tmpcat40\tmpcat40index\n");
    for (i, (raw, id, class)) in CATEGORIES.iter().enumerate() {
        s += &format!(
            "{}\t{raw}\t{raw}\t{}\t{id}\t\t{raw}\t{class}\t\t\t\t\t\t\t\t{class}\t{id}\n",
            i + 1,
            1000 - 10 * i
        );
    }
    s
}

#[derive(Clone, Debug, Serialize)]
pub struct Bump {
    pub center: [f64; 2],
    pub amplitude: f64,
    pub sigma: f64,
}

/// The injected floor warp, in the aligned frame.
#[derive(Clone, Debug, Serialize)]
pub struct FloorWarp {
    pub z0: f64,
    pub tilt: [f64; 2],
    pub bumps: Vec<Bump>,
}

impl FloorWarp {
    /// Height of the floor surface at (x, y) in the aligned frame.
    pub fn height(&self, x: f64, y: f64) -> f64 {
        let mut z = self.z0 + self.tilt[0] * x + self.tilt[1] * y;
        for b in &self.bumps {
            let d2 = (x - b.center[0]).powi(2) + (y - b.center[1]).powi(2);
            z += b.amplitude * (-d2 / (2.0 * b.sigma * b.sigma)).exp();
        }
        z
    }
}

#[derive(Clone, Debug, Serialize)]
pub struct InstanceTruth {
    pub object_id: u32,
    pub label: String,
    pub nyu40id: u32,
    pub receptacle: bool,
    /// Height of the (highest) top surface above the unwarped floor, metres.
    pub top_height: Option<f64>,
    /// xy footprint in the aligned frame: [xmin, ymin, xmax, ymax].
    pub footprint: [f64; 4],
    /// Clutter instances standing on this one's top (or shelf boards).
    pub clutter_on_top: Vec<u32>,
    /// For clutter: bottom and top height above the unwarped floor.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub height_range: Option<[f64; 2]>,
}

/// A generated scene in the aligned, unwarped-frame description plus its mesh.
pub struct Scene {
    pub name: String,
    pub positions: Vec<[f32; 3]>,
    pub colors: Vec<[u8; 4]>,
    pub triangles: Vec<[u32; 3]>,
    /// Per vertex: NYU40 label, instance (object id, 0 = none), segment id.
    pub labels: Vec<u32>,
    pub instances: Vec<u32>,
    pub segments: Vec<u32>,
    /// object id -> raw label, with its segments
    pub groups: Vec<(u32, String, Vec<u32>)>,
    pub warp: FloorWarp,
    /// Row-major 4x4 that maps stored coordinates to the aligned frame; `None` = identity, no file.
    pub axis_alignment: Option<[[f64; 4]; 4]>,
    pub floor_polygon: Vec<[f64; 2]>,
    pub truth: Vec<InstanceTruth>,
    pub room_kind: String,
}

struct Builder<'a> {
    rng: &'a mut ChaCha8Rng,
    pos: Vec<DVec3>,
    normals: Vec<DVec3>,
    colors: Vec<[u8; 4]>,
    tris: Vec<[u32; 3]>,
    labels: Vec<u32>,
    instances: Vec<u32>,
    segments: Vec<u32>,
    next_segment: u32,
    groups: Vec<(u32, String, Vec<u32>)>,
}

/// Triangle edge length of furniture and floor, and of walls.
const FINE: f64 = 0.03;
const WALL_STEP: f64 = 0.04;
/// Cells per segment side: segments of about 30 cm, like ScanNet's over-segmentation.
const SEG_CELLS: usize = 10;

impl Builder<'_> {
    fn new_instance(&mut self, id: u32, raw: &str) {
        self.groups.push((id, raw.to_string(), Vec::new()));
    }

    /// A rectangular patch origin + a u + b v, (a, b) in [0,1]^2, facing u x v, with cells
    /// dropped where `keep(a_m, b_m)` (metres along u and v) is false.
    fn patch(
        &mut self,
        origin: DVec3,
        u: DVec3,
        v: DVec3,
        step: f64,
        instance: u32,
        color: [u8; 3],
        keep: &dyn Fn(f64, f64) -> bool,
    ) {
        let nu = ((u.length() / step).ceil() as usize).max(1);
        let nv = ((v.length() / step).ceil() as usize).max(1);
        let normal = u.cross(v).normalize_or_zero();
        let label = self.groups.iter().find(|g| g.0 == instance).map(|g| nyu_of(&g.1)).unwrap_or(0);
        let seg_cols = nu.div_ceil(SEG_CELLS);
        let seg_base = self.next_segment;
        self.next_segment += (seg_cols * nv.div_ceil(SEG_CELLS)) as u32;
        let base = self.pos.len() as u32;
        let mut used = vec![false; (nu + 1) * (nv + 1)];
        let mut cells = Vec::new();
        for j in 0..nv {
            for i in 0..nu {
                let (a, b) = ((i as f64 + 0.5) / nu as f64, (j as f64 + 0.5) / nv as f64);
                if keep(a * u.length(), b * v.length()) {
                    cells.push((i, j));
                    for (di, dj) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
                        used[(j + dj) * (nu + 1) + i + di] = true;
                    }
                }
            }
        }
        let mut index = vec![u32::MAX; used.len()];
        let mut segs_used = std::collections::BTreeSet::new();
        for j in 0..=nv {
            for i in 0..=nu {
                let k = j * (nu + 1) + i;
                if !used[k] {
                    continue;
                }
                index[k] = base + (self.pos.len() as u32 - base);
                let p = origin + u * (i as f64 / nu as f64) + v * (j as f64 / nv as f64);
                self.pos.push(p);
                self.normals.push(normal);
                let shade = 0.85 + 0.15 * (p.z / 2.5).clamp(0.0, 1.0);
                let c = color.map(|x| ((x as f64 * shade) + normal_jitter(self.rng, 6.0)).clamp(0.0, 255.0) as u8);
                self.colors.push([c[0], c[1], c[2], 255]);
                self.labels.push(label);
                self.instances.push(instance);
                let seg = seg_base + ((j.min(nv - 1) / SEG_CELLS) * seg_cols + i.min(nu - 1) / SEG_CELLS) as u32;
                self.segments.push(seg);
                segs_used.insert(seg);
            }
        }
        for (i, j) in cells {
            let a = index[j * (nu + 1) + i];
            let b = index[j * (nu + 1) + i + 1];
            let c = index[(j + 1) * (nu + 1) + i + 1];
            let d = index[(j + 1) * (nu + 1) + i];
            self.tris.push([a, b, c]);
            self.tris.push([a, c, d]);
        }
        if let Some(g) = self.groups.iter_mut().find(|g| g.0 == instance) {
            g.2.extend(segs_used);
        }
    }

    fn full(&mut self, origin: DVec3, u: DVec3, v: DVec3, step: f64, instance: u32, color: [u8; 3]) {
        self.patch(origin, u, v, step, instance, color, &|_, _| true);
    }

    /// An axis-aligned box without its bottom (unseen by a scanner), faces outward.
    fn cuboid(&mut self, min: DVec3, max: DVec3, instance: u32, color: [u8; 3]) {
        let d = max - min;
        let (x, y, z) = (DVec3::X * d.x, DVec3::Y * d.y, DVec3::Z * d.z);
        // each patch faces u x v, outward
        self.full(DVec3::new(min.x, min.y, max.z), x, y, FINE, instance, color);
        self.full(min, x, z, FINE, instance, color);
        self.full(DVec3::new(min.x, max.y, min.z), z, x, FINE, instance, color);
        self.full(min, z, y, FINE, instance, color);
        self.full(DVec3::new(max.x, min.y, min.z), y, z, FINE, instance, color);
    }
}

fn normal_jitter(rng: &mut ChaCha8Rng, sigma: f64) -> f64 {
    normal(rng, sigma)
}

/// Axis-aligned rectangle in xy.
#[derive(Clone, Copy, Debug)]
struct Rect {
    x0: f64,
    y0: f64,
    x1: f64,
    y1: f64,
}

impl Rect {
    fn overlaps(&self, o: &Rect, margin: f64) -> bool {
        self.x0 < o.x1 + margin && o.x0 < self.x1 + margin && self.y0 < o.y1 + margin && o.y0 < self.y1 + margin
    }
    fn inside(&self, polygon: &[[f64; 2]]) -> bool {
        [(self.x0, self.y0), (self.x1, self.y0), (self.x1, self.y1), (self.x0, self.y1)]
            .iter()
            .all(|&(x, y)| point_in_polygon(x, y, polygon))
    }
}

fn point_in_polygon(x: f64, y: f64, poly: &[[f64; 2]]) -> bool {
    let mut inside = false;
    let n = poly.len();
    for i in 0..n {
        let [xi, yi] = poly[i];
        let [xj, yj] = poly[(i + n - 1) % n];
        if (yi > y) != (yj > y) && x < (xj - xi) * (y - yi) / (yj - yi) + xi {
            inside = !inside;
        }
    }
    inside
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Furniture {
    Table,
    CoffeeTable,
    Desk,
    Counter,
    Shelf,
    Bookshelf,
    Cabinet,
    Chair,
    Bed,
    Sofa,
    Refrigerator,
}

impl Furniture {
    fn raw(self) -> &'static str {
        match self {
            Furniture::Table => "table",
            Furniture::CoffeeTable => "coffee table",
            Furniture::Desk => "desk",
            Furniture::Counter => "kitchen counter",
            Furniture::Shelf => "shelf",
            Furniture::Bookshelf => "bookshelf",
            Furniture::Cabinet => "cabinet",
            Furniture::Chair => "chair",
            Furniture::Bed => "bed",
            Furniture::Sofa => "couch",
            Furniture::Refrigerator => "refrigerator",
        }
    }
    fn is_receptacle(self) -> bool {
        matches!(
            self,
            Furniture::Table
                | Furniture::CoffeeTable
                | Furniture::Desk
                | Furniture::Counter
                | Furniture::Shelf
                | Furniture::Bookshelf
                | Furniture::Cabinet
        )
    }
    /// (width, depth) ranges and whether it stands against a wall.
    fn footprint(self, rng: &mut ChaCha8Rng) -> (f64, f64, bool) {
        let r = |rng: &mut ChaCha8Rng, a: f64, b: f64| rng.random_range(a..b);
        match self {
            Furniture::Table => (r(rng, 1.0, 1.6), r(rng, 0.7, 0.9), false),
            Furniture::CoffeeTable => (r(rng, 0.8, 1.2), r(rng, 0.5, 0.7), false),
            Furniture::Desk => (r(rng, 1.1, 1.6), r(rng, 0.6, 0.75), true),
            Furniture::Counter => (r(rng, 1.5, 2.4), 0.62, true),
            Furniture::Shelf => (r(rng, 0.8, 1.2), 0.35, true),
            Furniture::Bookshelf => (r(rng, 0.8, 1.0), 0.32, true),
            Furniture::Cabinet => (r(rng, 0.6, 1.2), 0.45, true),
            Furniture::Chair => (0.48, 0.5, false),
            Furniture::Bed => (r(rng, 1.4, 1.6), 2.0, true),
            Furniture::Sofa => (r(rng, 1.8, 2.2), 0.9, true),
            Furniture::Refrigerator => (0.7, 0.7, true),
        }
    }
}

const WOOD: [u8; 3] = [150, 105, 65];

/// Builds one piece in a local frame (x along its width, y along its depth, the back at
/// y = depth) placed by `to_world`; returns the heights of its receptacle tops.
fn build_furniture(b: &mut Builder, kind: Furniture, id: u32, rect: Rect, rng: &mut ChaCha8Rng) -> Vec<f64> {
    let (x0, y0, x1, y1) = (rect.x0, rect.y0, rect.x1, rect.y1);
    let p = |x: f64, y: f64, z: f64| DVec3::new(x, y, z);
    let color = [
        (WOOD[0] as i32 + rng.random_range(-40..40)).clamp(0, 255) as u8,
        (WOOD[1] as i32 + rng.random_range(-30..30)).clamp(0, 255) as u8,
        (WOOD[2] as i32 + rng.random_range(-30..30)).clamp(0, 255) as u8,
    ];
    let legs = |b: &mut Builder, h: f64, t: f64| {
        for (lx, ly) in [(x0, y0), (x1 - t, y0), (x0, y1 - t), (x1 - t, y1 - t)] {
            b.cuboid(p(lx, ly, 0.0), p(lx + t, ly + t, h), id, color);
        }
    };
    match kind {
        Furniture::Table | Furniture::CoffeeTable | Furniture::Desk => {
            let h = match kind {
                Furniture::CoffeeTable => rng.random_range(0.40..0.46),
                _ => rng.random_range(0.72..0.77),
            };
            b.cuboid(p(x0, y0, h - 0.04), p(x1, y1, h), id, color);
            if kind == Furniture::Desk {
                b.cuboid(p(x0, y0, 0.0), p(x0 + 0.03, y1, h - 0.04), id, color);
                b.cuboid(p(x1 - 0.03, y0, 0.0), p(x1, y1, h - 0.04), id, color);
            } else {
                legs(b, h - 0.04, 0.05);
            }
            vec![h]
        }
        Furniture::Counter | Furniture::Cabinet => {
            let h = if kind == Furniture::Counter { rng.random_range(0.88..0.93) } else { rng.random_range(0.5..1.0) };
            b.cuboid(p(x0, y0, 0.0), p(x1, y1, h), id, color);
            vec![h]
        }
        Furniture::Shelf | Furniture::Bookshelf => {
            let h = if kind == Furniture::Bookshelf { rng.random_range(1.6..1.8) } else { rng.random_range(1.0..1.75) };
            let boards = if kind == Furniture::Bookshelf { 5 } else { rng.random_range(3..5) };
            b.cuboid(p(x0, y0, 0.0), p(x0 + 0.02, y1, h), id, color);
            b.cuboid(p(x1 - 0.02, y0, 0.0), p(x1, y1, h), id, color);
            b.full(p(x0, y1, 0.0), DVec3::Z * h, DVec3::X * (x1 - x0), FINE, id, color);
            let mut tops = Vec::new();
            for k in 0..boards {
                let z = 0.1 + (h - 0.1) * k as f64 / (boards - 1) as f64;
                b.cuboid(p(x0 + 0.02, y0, z - 0.02), p(x1 - 0.02, y1, z), id, color);
                if z >= 0.4 {
                    tops.push(z);
                }
            }
            tops
        }
        Furniture::Chair => {
            legs(b, 0.42, 0.04);
            b.cuboid(p(x0, y0, 0.42), p(x1, y1, 0.46), id, color);
            b.cuboid(p(x0, y1 - 0.04, 0.46), p(x1, y1, 0.9), id, color);
            vec![]
        }
        Furniture::Bed => {
            b.cuboid(p(x0, y0, 0.0), p(x1, y1, 0.5), id, [200, 200, 215]);
            b.cuboid(p(x0, y1 - 0.06, 0.0), p(x1, y1, 1.0), id, color);
            vec![]
        }
        Furniture::Sofa => {
            let c = [90, 90, 120];
            b.cuboid(p(x0, y0, 0.0), p(x1, y1, 0.45), id, c);
            b.cuboid(p(x0, y1 - 0.2, 0.45), p(x1, y1, 0.85), id, c);
            b.cuboid(p(x0, y0, 0.45), p(x0 + 0.18, y1 - 0.2, 0.62), id, c);
            b.cuboid(p(x1 - 0.18, y0, 0.45), p(x1, y1 - 0.2, 0.62), id, c);
            vec![]
        }
        Furniture::Refrigerator => {
            b.cuboid(p(x0, y0, 0.0), p(x1, y1, 1.8), id, [225, 225, 225]);
            vec![]
        }
    }
}

/// Room plans: furniture lists of a kind of room.
fn room_furniture(kind: usize) -> (&'static str, Vec<Furniture>) {
    use Furniture::*;
    match kind % 4 {
        0 => ("living room", vec![Sofa, CoffeeTable, Bookshelf, Shelf, Cabinet, Table, Chair, Chair]),
        1 => ("bedroom", vec![Bed, Desk, Chair, Cabinet, Shelf, Cabinet]),
        2 => ("kitchen", vec![Counter, Counter, Refrigerator, Table, Chair, Chair, Cabinet, Shelf]),
        _ => ("office", vec![Desk, Desk, Chair, Chair, Bookshelf, Shelf, Cabinet, Table]),
    }
}

pub struct SceneOptions {
    pub name: String,
    pub seed: u64,
    pub kind: usize,
    /// Whether the scene ships an `axisAlignment` (ScanNet test scenes do not).
    pub with_alignment: bool,
}

pub fn generate_scene(o: &SceneOptions) -> Scene {
    let mut rng = ChaCha8Rng::seed_from_u64(o.seed);
    let (room_kind, furniture) = room_furniture(o.kind);
    // room outline: a rectangle, sometimes with one corner cut out (L shape)
    let w: f64 = rng.random_range(4.0..6.5);
    let d: f64 = rng.random_range(3.5..5.5);
    let polygon: Vec<[f64; 2]> = if rng.random_bool(0.4) {
        let cx = w * rng.random_range(0.55..0.7);
        let cy = d * rng.random_range(0.55..0.7);
        vec![[0.0, 0.0], [w, 0.0], [w, cy], [cx, cy], [cx, d], [0.0, d]]
    } else {
        vec![[0.0, 0.0], [w, 0.0], [w, d], [0.0, d]]
    };
    let wall_h: f64 = rng.random_range(2.5..2.8);
    let mut scene_rng = ChaCha8Rng::seed_from_u64(o.seed ^ 0x5eed);
    let mut b = Builder {
        rng: &mut scene_rng,
        pos: Vec::new(),
        normals: Vec::new(),
        colors: Vec::new(),
        tris: Vec::new(),
        labels: Vec::new(),
        instances: Vec::new(),
        segments: Vec::new(),
        next_segment: 1,
        groups: Vec::new(),
    };
    let mut truth = Vec::new();
    let mut next_id = 1u32;
    let mut new_id = |b: &mut Builder, raw: &str| {
        let id = next_id;
        next_id += 1;
        b.new_instance(id, raw);
        id
    };
    // floor
    let floor_id = new_id(&mut b, "floor");
    let poly = polygon.clone();
    b.patch(DVec3::ZERO, DVec3::X * w, DVec3::Y * d, FINE, floor_id, [128, 118, 105], &move |x, y| {
        point_in_polygon(x, y, &poly)
    });
    truth.push(InstanceTruth {
        object_id: floor_id,
        label: "floor".into(),
        nyu40id: nyu40::FLOOR,
        receptacle: false,
        top_height: None,
        footprint: [0.0, 0.0, w, d],
        clutter_on_top: vec![],
        height_range: None,
    });
    // walls with one door and some windows
    let n = polygon.len();
    let longest = (0..n).max_by(|&a, &c| {
        let la = dist2(polygon[a], polygon[(a + 1) % n]);
        let lc = dist2(polygon[c], polygon[(c + 1) % n]);
        la.total_cmp(&lc)
    });
    let door_wall = rng.random_range(0..n);
    let mut openings_xy: Vec<Rect> = Vec::new();
    for k in 0..n {
        let a = polygon[k];
        let c = polygon[(k + 1) % n];
        let len = dist2(a, c).sqrt();
        let dir = DVec3::new(c[0] - a[0], c[1] - a[1], 0.0) / len;
        let origin = DVec3::new(a[0], a[1], 0.0);
        let wall_id = new_id(&mut b, "wall");
        // openings in wall coordinates (s along, z up): doors reach the floor, windows do not
        let mut openings: Vec<(f64, f64, f64, f64, &str)> = Vec::new();
        if k == door_wall && len > 1.5 {
            let s = rng.random_range(0.3..len - 1.2);
            openings.push((s, s + 0.9, 0.0, 2.05, "door"));
        }
        if (Some(k) == longest || rng.random_bool(0.4)) && len > 2.5 {
            let s = if openings.is_empty() {
                rng.random_range(0.4..len - 1.6)
            } else if openings[0].0 > 1.8 {
                0.4
            } else {
                openings[0].1 + 0.3
            };
            if s + 1.2 < len - 0.2 {
                openings.push((s, s + 1.2, 0.9, 2.1, "window"));
            }
        }
        let ops = openings.clone();
        // the wall sheet faces into the room (the polygon is counter-clockwise)
        b.patch(origin, DVec3::Z * wall_h, dir * len, WALL_STEP, wall_id, [215, 210, 200], &move |z, s| {
            !ops.iter().any(|o| s > o.0 && s < o.1 && z > o.2 && z < o.3)
        });
        truth.push(InstanceTruth {
            object_id: wall_id,
            label: "wall".into(),
            nyu40id: nyu40::WALL,
            receptacle: false,
            top_height: None,
            footprint: bbox2(a, c),
            clutter_on_top: vec![],
            height_range: None,
        });
        let inward = DVec3::new(-dir.y, dir.x, 0.0);
        for (s0, s1, z0, z1, kind) in openings {
            let id = new_id(&mut b, kind);
            let o = origin + dir * s0 - inward * 0.04 + DVec3::Z * z0;
            let color = if kind == "door" { [120, 80, 50] } else { [170, 200, 220] };
            b.full(o, DVec3::Z * (z1 - z0), dir * (s1 - s0), FINE, id, color);
            let p0 = origin + dir * s0;
            let p1 = origin + dir * s1;
            if kind == "door" {
                // keep the doorway free of furniture
                openings_xy.push(Rect {
                    x0: p0.x.min(p1.x) - 0.9,
                    y0: p0.y.min(p1.y) - 0.9,
                    x1: p0.x.max(p1.x) + 0.9,
                    y1: p0.y.max(p1.y) + 0.9,
                });
            }
            truth.push(InstanceTruth {
                object_id: id,
                label: kind.into(),
                nyu40id: nyu_of(kind),
                receptacle: false,
                top_height: None,
                footprint: bbox2([p0.x, p0.y], [p1.x, p1.y]),
                clutter_on_top: vec![],
                height_range: None,
            });
        }
    }
    // furniture: against walls where they belong, else free-standing, never overlapping
    let mut placed: Vec<Rect> = openings_xy.clone();
    // (instance, footprint, top height, free height above it)
    let mut receptacle_tops: Vec<(u32, Rect, f64, f64)> = Vec::new();
    for kind in furniture {
        let (fw, fd, at_wall) = kind.footprint(&mut rng);
        let mut chosen = None;
        for _ in 0..200 {
            let rect = if at_wall {
                let k = rng.random_range(0..n);
                let a = polygon[k];
                let c = polygon[(k + 1) % n];
                let len = dist2(a, c).sqrt();
                if len < fw + 0.2 {
                    continue;
                }
                let dir = [(c[0] - a[0]) / len, (c[1] - a[1]) / len];
                let inward = [-dir[1], dir[0]];
                let s = rng.random_range(0.05..len - fw - 0.05);
                // only axis-aligned walls: the outline is rectilinear
                let p0 = [a[0] + dir[0] * s + inward[0] * 0.02, a[1] + dir[1] * s + inward[1] * 0.02];
                let p1 = [p0[0] + dir[0] * fw + inward[0] * fd, p0[1] + dir[1] * fw + inward[1] * fd];
                Rect { x0: p0[0].min(p1[0]), y0: p0[1].min(p1[1]), x1: p0[0].max(p1[0]), y1: p0[1].max(p1[1]) }
            } else {
                let (sw, sd) = if rng.random_bool(0.5) { (fw, fd) } else { (fd, fw) };
                let x = rng.random_range(0.3..(w - sw - 0.3).max(0.31));
                let y = rng.random_range(0.3..(d - sd - 0.3).max(0.31));
                Rect { x0: x, y0: y, x1: x + sw, y1: y + sd }
            };
            let margin = if kind == Furniture::Chair { 0.15 } else { 0.5 };
            if rect.inside(&polygon) && !placed.iter().any(|r| r.overlaps(&rect, margin)) {
                chosen = Some(rect);
                break;
            }
        }
        let Some(rect) = chosen else { continue };
        placed.push(rect);
        let id = new_id(&mut b, kind.raw());
        let tops = build_furniture(&mut b, kind, id, rect, &mut rng);
        let top = tops.iter().copied().fold(None, |m: Option<f64>, t| Some(m.map_or(t, |m| m.max(t))));
        if kind.is_receptacle() {
            let mut sorted = tops.clone();
            sorted.sort_by(|a, b| a.total_cmp(b));
            for (k, &t) in sorted.iter().enumerate() {
                // a shelf board's clutter must fit under the board above (boards are 2 cm thick)
                let clearance = sorted.get(k + 1).map_or(f64::INFINITY, |&above| above - 0.02 - t);
                receptacle_tops.push((id, rect, t, clearance));
            }
        }
        truth.push(InstanceTruth {
            object_id: id,
            label: kind.raw().into(),
            nyu40id: nyu_of(kind.raw()),
            receptacle: kind.is_receptacle(),
            top_height: if kind.is_receptacle() { top } else { None },
            footprint: [rect.x0, rect.y0, rect.x1, rect.y1],
            clutter_on_top: vec![],
            height_range: None,
        });
    }
    // clutter on some receptacle tops, blocking part of them
    for (rid, rect, top, clearance) in receptacle_tops.clone() {
        if !rng.random_bool(0.6) {
            continue;
        }
        let count = rng.random_range(1..4);
        let mut on_this_top: Vec<Rect> = Vec::new();
        for _ in 0..count {
            let raw = ["box", "books", "lamp", "bag"][rng.random_range(0..4)];
            let (cw, cd, ch): (f64, f64, f64) = match raw {
                "books" => (rng.random_range(0.15..0.3), 0.2, rng.random_range(0.1..0.25)),
                "lamp" => (0.15, 0.15, rng.random_range(0.25..0.45)),
                _ => (rng.random_range(0.15..0.35), rng.random_range(0.15..0.3), rng.random_range(0.1..0.3)),
            };
            if rect.x1 - rect.x0 < cw + 0.1 || rect.y1 - rect.y0 < cd + 0.1 {
                continue;
            }
            let ch = ch.min(clearance - 0.03);
            let x = rng.random_range(rect.x0 + 0.05..rect.x1 - cw - 0.05);
            let y = rng.random_range(rect.y0 + 0.05..rect.y1 - cd - 0.05);
            let footprint = Rect { x0: x, y0: y, x1: x + cw, y1: y + cd };
            if ch < 0.05 || on_this_top.iter().any(|r| r.overlaps(&footprint, 0.01)) {
                continue;
            }
            on_this_top.push(footprint);
            let id = new_id(&mut b, raw);
            let color = [rng.random_range(40..230), rng.random_range(40..230), rng.random_range(40..230)];
            b.cuboid(DVec3::new(x, y, top), DVec3::new(x + cw, y + cd, top + ch), id, color);
            if let Some(t) = truth.iter_mut().find(|t| t.object_id == rid) {
                t.clutter_on_top.push(id);
            }
            truth.push(InstanceTruth {
                object_id: id,
                label: raw.into(),
                nyu40id: nyu_of(raw),
                receptacle: false,
                top_height: None,
                footprint: [x, y, x + cw, y + cd],
                clutter_on_top: vec![],
                height_range: Some([top, top + ch]),
            });
        }
    }
    // warp (tilt and bumps), noise along normals, then the unaligned storage frame
    let warp = FloorWarp {
        z0: rng.random_range(-0.3..0.3),
        tilt: [rng.random_range(-0.006..0.006), rng.random_range(-0.006..0.006)],
        bumps: (0..rng.random_range(2..5))
            .map(|_| Bump {
                center: [rng.random_range(0.0..w), rng.random_range(0.0..d)],
                amplitude: rng.random_range(-0.04..0.04),
                sigma: rng.random_range(0.4..1.2),
            })
            .collect(),
    };
    let noise_sigma = 0.003;
    let theta: f64 = rng.random_range(-0.7..0.7);
    let shift = [rng.random_range(-3.0..3.0), rng.random_range(-3.0..3.0)];
    // aligned = M * stored with M = [R(theta) | shift]; stored = M^-1 aligned
    let (c, s) = (theta.cos(), theta.sin());
    let m = [[c, -s, 0.0, shift[0]], [s, c, 0.0, shift[1]], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]];
    let mut positions = Vec::with_capacity(b.pos.len());
    for (p, nrm) in b.pos.iter().zip(&b.normals) {
        let mut q = *p + *nrm * normal(b.rng, noise_sigma);
        q.z += warp.height(p.x, p.y);
        let stored = if o.with_alignment {
            let (x, y) = (q.x - shift[0], q.y - shift[1]);
            DVec3::new(c * x + s * y, -s * x + c * y, q.z)
        } else {
            q
        };
        positions.push([stored.x as f32, stored.y as f32, stored.z as f32]);
    }
    let colors = std::mem::take(&mut b.colors);
    Scene {
        name: o.name.clone(),
        positions,
        colors,
        triangles: b.tris,
        labels: b.labels,
        instances: b.instances,
        segments: b.segments,
        groups: b.groups,
        warp,
        axis_alignment: o.with_alignment.then_some(m),
        floor_polygon: polygon,
        truth,
        room_kind: room_kind.into(),
    }
}

fn dist2(a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)
}

fn bbox2(a: [f64; 2], b: [f64; 2]) -> [f64; 4] {
    [a[0].min(b[0]), a[1].min(b[1]), a[0].max(b[0]), a[1].max(b[1])]
}
