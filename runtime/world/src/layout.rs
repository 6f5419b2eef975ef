//! The vector layout of a procedural city: roads, a river, city blocks with a
//! land use each, buildings, trees, vehicles, and the named landmarks and
//! target objects that instructions refer to.
//!
//! The layout is cheap to build (milliseconds), so episode generation uses it
//! without rasterising; `render` turns it into the orthophoto and height raster.
//! Generation draws from one ChaCha8 stream in a fixed order and keeps every
//! collection in a `Vec`, so the same seed always gives the same layout.

use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::error::WorldError;
use crate::geom::{self, Bounds, OrientedRect, Point};
use crate::names;
use crate::noise;

/// Size and resolution of a generated world.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct WorldConfig {
    /// East–west extent in metres.
    pub width_m: f64,
    /// North–south extent in metres.
    pub height_m: f64,
    /// Orthophoto and height raster resolution.
    pub metres_per_pixel: f64,
    /// Terrain elevation (the world is flat); CityNav views use `z - ground_level`.
    pub ground_level: f64,
}

impl Default for WorldConfig {
    fn default() -> Self {
        Self {
            width_m: 1024.0,
            height_m: 1024.0,
            metres_per_pixel: 0.5,
            ground_level: 0.0,
        }
    }
}

impl WorldConfig {
    pub fn validate(&self) -> Result<(), WorldError> {
        let bad = |what: &str, expected: &str, found: f64| WorldError::InvalidArgument {
            what: format!("WorldConfig.{what}"),
            expected: expected.to_string(),
            found: found.to_string(),
        };
        for (name, v) in [("width_m", self.width_m), ("height_m", self.height_m)] {
            if !(400.0..=8192.0).contains(&v) {
                return Err(bad(name, "a finite extent between 400 and 8192 metres", v));
            }
        }
        if !(self.metres_per_pixel >= 0.05 && self.metres_per_pixel <= 2.0) {
            return Err(bad(
                "metres_per_pixel",
                "a resolution between 0.05 and 2.0 m/px",
                self.metres_per_pixel,
            ));
        }
        if !self.ground_level.is_finite() {
            return Err(bad("ground_level", "a finite elevation", self.ground_level));
        }
        Ok(())
    }

    /// Raster size in pixels (columns, rows).
    pub fn pixels(&self) -> (u32, u32) {
        (
            (self.width_m / self.metres_per_pixel).round() as u32,
            (self.height_m / self.metres_per_pixel).round() as u32,
        )
    }

    pub fn bounds(&self) -> Bounds {
        Bounds::new(0.0, 0.0, self.width_m, self.height_m)
    }
}

/// What a target object is.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ObjectCategory {
    House,
    Building,
    Warehouse,
    Church,
    School,
    Stadium,
    WaterTower,
    StorageTank,
    Container,
    Car,
    Truck,
    Bus,
    SwimmingPool,
    TennisCourt,
    SoccerField,
    Fountain,
    Pavilion,
}

impl ObjectCategory {
    /// The noun used in instructions.
    pub fn noun(&self) -> &'static str {
        match self {
            ObjectCategory::House => "house",
            ObjectCategory::Building => "building",
            ObjectCategory::Warehouse => "warehouse",
            ObjectCategory::Church => "church",
            ObjectCategory::School => "school building",
            ObjectCategory::Stadium => "stadium",
            ObjectCategory::WaterTower => "water tower",
            ObjectCategory::StorageTank => "storage tank",
            ObjectCategory::Container => "shipping container",
            ObjectCategory::Car => "car",
            ObjectCategory::Truck => "truck",
            ObjectCategory::Bus => "bus",
            ObjectCategory::SwimmingPool => "swimming pool",
            ObjectCategory::TennisCourt => "tennis court",
            ObjectCategory::SoccerField => "soccer field",
            ObjectCategory::Fountain => "fountain",
            ObjectCategory::Pavilion => "pavilion",
        }
    }

    /// Whether the colour refers to a roof (buildings) or to the object itself.
    pub fn has_roof(&self) -> bool {
        matches!(
            self,
            ObjectCategory::House
                | ObjectCategory::Building
                | ObjectCategory::Warehouse
                | ObjectCategory::Church
                | ObjectCategory::School
                | ObjectCategory::Stadium
                | ObjectCategory::Pavilion
        )
    }

    pub fn is_vehicle(&self) -> bool {
        matches!(
            self,
            ObjectCategory::Car | ObjectCategory::Truck | ObjectCategory::Bus
        )
    }
}

/// Footprint shape, as an instruction would name it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Shape {
    Rectangular,
    Square,
    LShaped,
    UShaped,
    CrossShaped,
    Round,
    Oval,
    Irregular,
}

impl Shape {
    pub fn adjective(&self) -> &'static str {
        match self {
            Shape::Rectangular => "rectangular",
            Shape::Square => "square",
            Shape::LShaped => "L-shaped",
            Shape::UShaped => "U-shaped",
            Shape::CrossShaped => "cross-shaped",
            Shape::Round => "round",
            Shape::Oval => "oval",
            Shape::Irregular => "irregular",
        }
    }
}

/// Size relative to other things of the same category.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SizeClass {
    Small,
    Medium,
    Large,
}

impl SizeClass {
    pub fn adjective(&self) -> &'static str {
        match self {
            SizeClass::Small => "small",
            SizeClass::Medium => "medium-sized",
            SizeClass::Large => "large",
        }
    }
}

/// Visual attributes instructions can refer to.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Attributes {
    /// A plain colour word ("red", "dark grey", ...); for buildings the roof colour.
    pub colour: String,
    pub shape: Shape,
    pub size: SizeClass,
}

/// A thing that can be the target of an episode.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct WorldObject {
    pub id: u32,
    pub category: ObjectCategory,
    /// Footprint, counter-clockwise, world metres.
    pub polygon: Vec<Point>,
    pub centroid: Point,
    /// Height above ground in metres.
    pub height_m: f64,
    pub attributes: Attributes,
    /// The landmark this object is (a named building), if any.
    pub landmark_id: Option<u32>,
}

/// What kind of named place a landmark is.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LandmarkCategory {
    Building,
    Park,
    ParkingLot,
    Water,
    Bridge,
    Road,
    Plaza,
    SportsField,
}

/// A named place with a polygon.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Landmark {
    pub id: u32,
    pub name: String,
    pub category: LandmarkCategory,
    pub polygon: Vec<Point>,
    pub centroid: Point,
    pub attributes: Attributes,
    /// The object this landmark is (named buildings), if any.
    pub object_id: Option<u32>,
}

/// A complete city: named landmarks and objects (public) and the drawing
/// primitives the renderer needs (crate-private).
#[derive(Clone, Debug)]
pub struct CityLayout {
    pub seed: u64,
    pub config: WorldConfig,
    pub bounds: Bounds,
    pub landmarks: Vec<Landmark>,
    pub objects: Vec<WorldObject>,
    pub(crate) scene: Scene,
}

impl CityLayout {
    /// Builds the layout for `seed`; the same inputs always give the same layout.
    pub fn generate(seed: u64, config: &WorldConfig) -> Result<CityLayout, WorldError> {
        config.validate()?;
        let mut g = Gen::new(seed, config);
        g.make_roads();
        g.make_river();
        g.fit_roads_to_river();
        g.make_blocks();
        g.assign_land_use();
        g.fill_blocks();
        g.road_vehicles();
        g.name_buildings();
        g.road_and_river_landmarks();
        Ok(g.finish())
    }

    pub fn landmark(&self, id: u32) -> Option<&Landmark> {
        self.landmarks.get(id as usize).filter(|l| l.id == id)
    }

    pub fn object(&self, id: u32) -> Option<&WorldObject> {
        self.objects.get(id as usize).filter(|o| o.id == id)
    }

    pub fn landmark_by_name(&self, name: &str) -> Option<&Landmark> {
        self.landmarks
            .iter()
            .find(|l| l.name.eq_ignore_ascii_case(name))
    }

    /// Named landmarks ordered by distance from `p` to their polygon (ties by id).
    pub fn landmarks_near(&self, p: Point, max_distance: f64) -> Vec<(&Landmark, f64)> {
        let mut v: Vec<(&Landmark, f64)> = self
            .landmarks
            .iter()
            .map(|l| (l, geom::point_polygon_distance(&l.polygon, p)))
            .filter(|(_, d)| *d <= max_distance)
            .collect();
        v.sort_by(|a, b| a.1.total_cmp(&b.1).then(a.0.id.cmp(&b.0.id)));
        v
    }

    /// Objects whose centroid lies within `radius` of `p`, nearest first.
    pub fn objects_near(&self, p: Point, radius: f64) -> Vec<(&WorldObject, f64)> {
        let mut v: Vec<(&WorldObject, f64)> = self
            .objects
            .iter()
            .map(|o| (o, geom::dist(o.centroid, p)))
            .filter(|(_, d)| *d <= radius)
            .collect();
        v.sort_by(|a, b| a.1.total_cmp(&b.1).then(a.0.id.cmp(&b.0.id)));
        v
    }
}

// ---------------------------------------------------------------------------
// Drawing primitives (crate-private; the renderer reads them).

#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) enum Ground {
    Lawn,
    ParkGrass,
    Concrete,
    Gravel,
    Asphalt,
    Tiles,
    Turf,
    Sand,
    Track,
}

#[derive(Clone, Debug)]
pub(crate) struct RoadSeg {
    pub rect: Bounds,
    pub vertical: bool,
    pub arterial: bool,
}

#[derive(Clone, Debug)]
pub(crate) enum Part {
    Rect(OrientedRect),
    Circle { c: Point, r: f64 },
    Poly(Vec<Point>),
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) enum RoofKind {
    Flat,
    Gable,
    Hip,
    Dome,
    Ribbed,
    /// An open-roofed stadium: ring roof around a playing field ellipse.
    Stadium {
        rx: f64,
        ry: f64,
    },
}

#[derive(Clone, Debug)]
pub(crate) struct BuildingDraw {
    pub parts: Vec<Part>,
    pub outline: Vec<Point>,
    pub height: f64,
    pub colour: [u8; 3],
    pub roof: RoofKind,
    pub details: Vec<OrientedRect>,
    pub helipad: Option<Point>,
}

#[derive(Clone, Debug)]
pub(crate) struct Tree {
    pub c: Point,
    pub r: f64,
    pub h: f64,
    pub tint: [u8; 3],
    pub conifer: bool,
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) enum VehicleKind {
    Car,
    Truck,
    Bus,
}

#[derive(Clone, Debug)]
pub(crate) struct VehicleDraw {
    pub rect: OrientedRect,
    pub colour: [u8; 3],
    pub kind: VehicleKind,
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) enum CourtKind {
    Tennis([u8; 3]),
    Soccer,
}

#[derive(Clone, Debug)]
pub(crate) struct Court {
    pub rect: Bounds,
    pub kind: CourtKind,
}

#[derive(Clone, Debug)]
pub(crate) struct River {
    pub vertical: bool,
    pub base: f64,
    pub waves: [(f64, f64, f64); 2],
    pub half_width: f64,
    pub length: f64,
}

impl River {
    /// Cross-axis coordinate of the centreline at along-axis coordinate `t`.
    pub fn centre(&self, t: f64) -> f64 {
        self.base
            + self
                .waves
                .iter()
                .map(|(a, l, p)| a * (std::f64::consts::TAU * t / l + p).sin())
                .sum::<f64>()
    }

    pub fn to_world(&self, along: f64, cross: f64) -> Point {
        if self.vertical {
            [cross, along]
        } else {
            [along, cross]
        }
    }

    /// (along, cross) of a world point.
    pub fn to_local(&self, p: Point) -> (f64, f64) {
        if self.vertical {
            (p[1], p[0])
        } else {
            (p[0], p[1])
        }
    }

    /// Cross-axis extent of the water over the along-range [t0, t1].
    pub fn water_extent(&self, t0: f64, t1: f64) -> (f64, f64) {
        let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
        let n = ((t1 - t0) / 2.0).ceil().max(1.0) as usize;
        for i in 0..=n {
            let c = self.centre(t0 + (t1 - t0) * i as f64 / n as f64);
            lo = lo.min(c);
            hi = hi.max(c);
        }
        (lo - self.half_width, hi + self.half_width)
    }

    pub fn polygon(&self, extra_half_width: f64) -> Vec<Point> {
        let hw = self.half_width + extra_half_width;
        let mut left = Vec::new();
        let mut right = Vec::new();
        let mut t = -12.0;
        while t <= self.length + 12.0 {
            let c = self.centre(t);
            left.push(self.to_world(t, c - hw));
            right.push(self.to_world(t, c + hw));
            t += 4.0;
        }
        right.reverse();
        left.extend(right);
        if geom::signed_area(&left) < 0.0 {
            left.reverse();
        }
        left
    }

    pub fn distance_to_centreline(&self, p: Point) -> f64 {
        let (along, cross) = self.to_local(p);
        (cross - self.centre(along)).abs()
    }
}

#[derive(Clone, Debug, Default)]
pub(crate) struct Scene {
    pub ground: Vec<(Vec<Point>, Ground)>,
    pub river: Option<River>,
    pub ponds: Vec<Vec<Point>>,
    pub roads: Vec<RoadSeg>,
    pub intersections: Vec<Bounds>,
    pub bridges: Vec<Bounds>,
    /// White line markings: from, to, width.
    pub lines: Vec<(Point, Point, f64)>,
    /// Hedges and fences between lots: from, to, width.
    pub hedges: Vec<(Point, Point, f64)>,
    pub paths: Vec<(Vec<Point>, f64)>,
    pub pools: Vec<Vec<Point>>,
    pub courts: Vec<Court>,
    pub fountains: Vec<(Point, f64)>,
    pub vehicles: Vec<VehicleDraw>,
    pub buildings: Vec<BuildingDraw>,
    pub trees: Vec<Tree>,
}

// ---------------------------------------------------------------------------
// Palettes: (name used in instructions, base colour).

const HOUSE_ROOFS: &[(&str, [u8; 3])] = &[
    ("red", [168, 72, 56]),
    ("red", [150, 58, 48]),
    ("brown", [118, 82, 62]),
    ("brown", [100, 72, 58]),
    ("dark grey", [78, 80, 86]),
    ("grey", [128, 128, 130]),
    ("grey", [104, 108, 116]),
    ("beige", [190, 172, 140]),
    ("orange", [196, 112, 60]),
    ("green", [84, 112, 88]),
    ("blue", [78, 96, 132]),
    ("black", [48, 48, 52]),
    ("white", [214, 212, 206]),
];

const FLAT_ROOFS: &[(&str, [u8; 3])] = &[
    ("light grey", [178, 178, 174]),
    ("light grey", [164, 166, 166]),
    ("white", [220, 220, 214]),
    ("white", [206, 208, 206]),
    ("dark grey", [92, 94, 98]),
    ("grey", [138, 138, 136]),
    ("beige", [186, 170, 144]),
    ("tan", [164, 148, 122]),
    ("green", [92, 122, 84]),
    ("blue", [72, 102, 148]),
    ("red", [152, 64, 52]),
    ("black", [56, 56, 60]),
];

const INDUSTRIAL_ROOFS: &[(&str, [u8; 3])] = &[
    ("light grey", [176, 180, 182]),
    ("white", [214, 216, 214]),
    ("blue", [88, 116, 150]),
    ("grey", [132, 136, 138]),
    ("brown", [138, 96, 70]),
    ("green", [96, 128, 104]),
];

const VEHICLE_COLOURS: &[(&str, [u8; 3], u32)] = &[
    ("white", [226, 226, 224], 28),
    ("black", [30, 30, 34], 15),
    ("silver", [176, 180, 184], 15),
    ("grey", [110, 112, 116], 12),
    ("red", [172, 30, 32], 8),
    ("blue", [36, 64, 140], 8),
    ("dark green", [34, 70, 48], 3),
    ("yellow", [222, 186, 38], 3),
    ("orange", [214, 106, 32], 2),
    ("beige", [188, 172, 138], 4),
];

const CONTAINER_COLOURS: &[(&str, [u8; 3])] = &[
    ("red", [160, 48, 40]),
    ("blue", [40, 78, 140]),
    ("green", [46, 110, 70]),
    ("orange", [206, 110, 40]),
    ("white", [214, 214, 210]),
    ("grey", [128, 130, 132]),
];

const SIDEWALK: f64 = 3.0;

// ---------------------------------------------------------------------------
// Generator.

#[derive(Clone, Debug)]
struct RoadLine {
    vertical: bool,
    centre: f64,
    width: f64,
    arterial: bool,
    name: String,
    segments: Vec<(f64, f64)>,
    bridge: Option<(f64, f64)>,
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Usage {
    Residential,
    Commercial,
    Industrial,
    Park,
    Parking,
    Plaza,
    Sports,
    School,
    Church,
    Stadium,
}

#[derive(Clone, Debug)]
struct Block {
    rect: Bounds,
    usage: Usage,
    /// 0 at the downtown centre, 1 at half the world size away.
    centrality: f64,
}

struct Gen {
    seed: u64,
    cfg: WorldConfig,
    bounds: Bounds,
    rng: ChaCha8Rng,
    roads: Vec<RoadLine>,
    river: Option<River>,
    river_name: String,
    blocks: Vec<Block>,
    scene: Scene,
    objects: Vec<WorldObject>,
    object_draw: Vec<Option<usize>>,
    landmarks: Vec<Landmark>,
    used_names: Vec<String>,
    water_tower_placed: bool,
}

fn jitter(rng: &mut ChaCha8Rng, c: [u8; 3], amount: i32) -> [u8; 3] {
    let d = rng.random_range(-amount..=amount);
    let mut out = [0u8; 3];
    for k in 0..3 {
        let e = rng.random_range(-amount / 3..=amount / 3);
        out[k] = (c[k] as i32 + d + e).clamp(0, 255) as u8;
    }
    out
}

fn pick<'a, T>(rng: &mut ChaCha8Rng, items: &'a [T]) -> &'a T {
    &items[rng.random_range(0..items.len())]
}

fn rect_outline(b: &Bounds) -> Vec<Point> {
    b.to_polygon()
}

fn rect_part(b: &Bounds) -> Part {
    Part::Rect(OrientedRect::axis_aligned(b))
}

/// Size class thresholds per category, by footprint area in m².
fn size_class(category: ObjectCategory, area: f64) -> SizeClass {
    let (small, medium) = match category {
        ObjectCategory::House => (95.0, 150.0),
        ObjectCategory::Building | ObjectCategory::School => (700.0, 2200.0),
        ObjectCategory::Warehouse => (1500.0, 3200.0),
        ObjectCategory::Church => (500.0, 800.0),
        ObjectCategory::StorageTank => (110.0, 250.0),
        ObjectCategory::SwimmingPool => (28.0, 45.0),
        ObjectCategory::Car => (7.8, 8.8),
        ObjectCategory::Container => (16.0, 28.0),
        ObjectCategory::Fountain => (60.0, 150.0),
        _ => return SizeClass::Medium,
    };
    if area < small {
        SizeClass::Small
    } else if area < medium {
        SizeClass::Medium
    } else {
        SizeClass::Large
    }
}

impl Gen {
    fn new(seed: u64, cfg: &WorldConfig) -> Self {
        Gen {
            seed,
            cfg: cfg.clone(),
            bounds: cfg.bounds(),
            rng: ChaCha8Rng::seed_from_u64(noise::derive_seed("aeronav-city", &[seed])),
            roads: Vec::new(),
            river: None,
            river_name: String::new(),
            blocks: Vec::new(),
            scene: Scene::default(),
            objects: Vec::new(),
            object_draw: Vec::new(),
            landmarks: Vec::new(),
            used_names: Vec::new(),
            water_tower_placed: false,
        }
    }

    fn add_object(
        &mut self,
        category: ObjectCategory,
        polygon: Vec<Point>,
        height_m: f64,
        colour: &str,
        shape: Shape,
        draw: Option<usize>,
    ) -> u32 {
        let mut polygon = polygon;
        if geom::signed_area(&polygon) < 0.0 {
            polygon.reverse();
        }
        let id = self.objects.len() as u32;
        let a = geom::area(&polygon);
        self.objects.push(WorldObject {
            id,
            category,
            centroid: geom::centroid(&polygon),
            polygon,
            height_m,
            attributes: Attributes {
                colour: colour.to_string(),
                shape,
                size: size_class(category, a),
            },
            landmark_id: None,
        });
        self.object_draw.push(draw);
        id
    }

    fn add_landmark(
        &mut self,
        name: String,
        category: LandmarkCategory,
        polygon: Vec<Point>,
        attributes: Attributes,
        object_id: Option<u32>,
    ) -> u32 {
        let mut polygon = polygon;
        if geom::signed_area(&polygon) < 0.0 {
            polygon.reverse();
        }
        let id = self.landmarks.len() as u32;
        self.used_names.push(name.clone());
        self.landmarks.push(Landmark {
            id,
            name,
            category,
            centroid: geom::centroid(&polygon),
            polygon,
            attributes,
            object_id,
        });
        if let Some(o) = object_id {
            self.objects[o as usize].landmark_id = Some(id);
        }
        id
    }

    /// First name from the pool (in a seeded order) not used yet.
    fn fresh_name(&mut self, pool: &[&str]) -> Option<String> {
        let mut order: Vec<&str> = pool.to_vec();
        order.shuffle(&mut self.rng);
        order
            .into_iter()
            .find(|n| !self.used_names.iter().any(|u| u == n))
            .map(|s| s.to_string())
    }

    fn add_building(&mut self, b: BuildingDraw) -> usize {
        self.scene.buildings.push(b);
        self.scene.buildings.len() - 1
    }

    fn add_tree(&mut self, c: Point, r: f64) {
        let conifer = self.rng.random_bool(0.2);
        let base = if conifer {
            [38, 70, 44]
        } else {
            *pick(
                &mut self.rng,
                &[[56, 92, 44], [66, 100, 50], [48, 84, 46], [74, 104, 52]],
            )
        };
        let tint = jitter(&mut self.rng, base, 10);
        let h = self.rng.random_range(6.0..15.0);
        self.scene.trees.push(Tree {
            c,
            r: if conifer { r * 0.75 } else { r },
            h,
            tint,
            conifer,
        });
    }

    // -- roads --------------------------------------------------------------

    fn road_lines(&mut self, vertical: bool) -> Vec<RoadLine> {
        let extent = if vertical {
            self.cfg.width_m
        } else {
            self.cfg.height_m
        };
        let length = if vertical {
            self.cfg.height_m
        } else {
            self.cfg.width_m
        };
        let mut out = Vec::new();
        let mut pos = self.rng.random_range(40.0..80.0);
        let phase = self.rng.random_range(0..3usize);
        let mut i = 0usize;
        while pos < extent - 40.0 {
            let arterial = i % 3 == phase;
            out.push(RoadLine {
                vertical,
                centre: pos,
                width: if arterial { 18.0 } else { 11.0 },
                arterial,
                name: String::new(),
                segments: vec![(0.0, length)],
                bridge: None,
            });
            i += 1;
            pos += self.rng.random_range(100.0..165.0);
        }
        out
    }

    fn make_roads(&mut self) {
        let mut v = self.road_lines(true);
        let mut h = self.road_lines(false);
        for (k, r) in v.iter_mut().enumerate() {
            r.name = format!("{} Avenue", names::ordinal(k + 1));
        }
        let mut pool: Vec<&str> = names::STREET_NAMES.to_vec();
        pool.shuffle(&mut self.rng);
        // Horizontal roads are named north to south, as a reader of a map would.
        h.sort_by(|a, b| b.centre.total_cmp(&a.centre));
        for (k, r) in h.iter_mut().enumerate() {
            let base = pool[k % pool.len()];
            r.name = if r.arterial {
                format!("{base} Boulevard")
            } else {
                format!("{base} Street")
            };
        }
        h.sort_by(|a, b| a.centre.total_cmp(&b.centre));
        self.roads = v;
        self.roads.extend(h);
    }

    fn make_river(&mut self) {
        if !self.rng.random_bool(0.9) {
            return;
        }
        let vertical = self.rng.random_bool(0.5);
        let (cross_extent, length) = if vertical {
            (self.cfg.width_m, self.cfg.height_m)
        } else {
            (self.cfg.height_m, self.cfg.width_m)
        };
        let base = self.rng.random_range(0.3..0.7) * cross_extent;
        let waves = [
            (
                self.rng.random_range(20.0..55.0),
                self.rng.random_range(500.0..900.0),
                self.rng.random_range(0.0..std::f64::consts::TAU),
            ),
            (
                self.rng.random_range(5.0..18.0),
                self.rng.random_range(150.0..300.0),
                self.rng.random_range(0.0..std::f64::consts::TAU),
            ),
        ];
        let half_width = self.rng.random_range(16.0..24.0);
        self.river = Some(River {
            vertical,
            base,
            waves,
            half_width,
            length,
        });
        self.river_name = self
            .fresh_name(names::RIVER_NAMES)
            .unwrap_or_else(|| "River".into());
        self.used_names.push(self.river_name.clone());
    }

    fn fit_roads_to_river(&mut self) {
        let Some(river) = self.river.clone() else {
            return;
        };
        // Roads parallel to the river that would run into it are dropped.
        self.roads.retain(|r| {
            if r.vertical != river.vertical {
                return true;
            }
            let mut t = 0.0;
            while t <= river.length {
                if (r.centre - river.centre(t)).abs() < river.half_width + r.width / 2.0 + 14.0 {
                    return false;
                }
                t += 4.0;
            }
            true
        });
        // Crossing roads: arterials bridge the river, local streets end at the banks.
        let crossing: Vec<usize> = (0..self.roads.len())
            .filter(|&i| self.roads[i].vertical != river.vertical)
            .collect();
        if !crossing.iter().any(|&i| self.roads[i].arterial) && !crossing.is_empty() {
            let mid = crossing[crossing.len() / 2];
            self.roads[mid].arterial = true;
            self.roads[mid].width = 18.0;
        }
        for &i in &crossing {
            let r = &mut self.roads[i];
            let (lo, hi) = river.water_extent(r.centre - r.width / 2.0, r.centre + r.width / 2.0);
            if r.arterial {
                r.bridge = Some((lo - 4.0, hi + 4.0));
            } else {
                let full = r.segments[0].1;
                r.segments = vec![(0.0, (lo - 8.0).max(0.0)), ((hi + 8.0).min(full), full)];
                r.segments.retain(|s| s.1 - s.0 > 5.0);
            }
        }
        // Street names of dropped roads may be reused later; nothing else refers to them.
    }

    fn road_rect(r: &RoadLine, seg: (f64, f64), extra: f64) -> Bounds {
        let hw = r.width / 2.0 + extra;
        if r.vertical {
            Bounds::new(r.centre - hw, seg.0, r.centre + hw, seg.1)
        } else {
            Bounds::new(seg.0, r.centre - hw, seg.1, r.centre + hw)
        }
    }

    fn covers(r: &RoadLine, t: f64) -> bool {
        r.segments.iter().any(|s| t >= s.0 && t <= s.1)
    }

    // -- blocks -------------------------------------------------------------

    fn intervals(&self, vertical: bool) -> Vec<(f64, f64)> {
        let mut lines: Vec<&RoadLine> = self
            .roads
            .iter()
            .filter(|r| r.vertical == vertical)
            .collect();
        lines.sort_by(|a, b| a.centre.total_cmp(&b.centre));
        let extent = if vertical {
            self.cfg.width_m
        } else {
            self.cfg.height_m
        };
        let mut out = Vec::new();
        let mut start = 0.0;
        for r in lines {
            out.push((start, r.centre - r.width / 2.0 - SIDEWALK));
            start = r.centre + r.width / 2.0 + SIDEWALK;
        }
        out.push((start, extent));
        out.retain(|(a, b)| b - a > 18.0);
        out
    }

    fn make_blocks(&mut self) {
        for r in &self.roads {
            for &seg in &r.segments {
                self.scene.roads.push(RoadSeg {
                    rect: Self::road_rect(r, seg, 0.0),
                    vertical: r.vertical,
                    arterial: r.arterial,
                });
            }
            if let Some(b) = r.bridge {
                self.scene.bridges.push(Self::road_rect(r, b, SIDEWALK));
            }
        }
        for v in self.roads.iter().filter(|r| r.vertical) {
            for h in self.roads.iter().filter(|r| !r.vertical) {
                if Self::covers(v, h.centre) && Self::covers(h, v.centre) {
                    self.scene.intersections.push(Bounds::new(
                        v.centre - v.width / 2.0,
                        h.centre - h.width / 2.0,
                        v.centre + v.width / 2.0,
                        h.centre + h.width / 2.0,
                    ));
                }
            }
        }
        let xs = self.intervals(true);
        let ys = self.intervals(false);
        let downtown = [
            self.rng.random_range(0.3..0.7) * self.cfg.width_m,
            self.rng.random_range(0.3..0.7) * self.cfg.height_m,
        ];
        let half = 0.5 * self.cfg.width_m.min(self.cfg.height_m);
        let river = self.river.clone();
        for &(x0, x1) in &xs {
            for &(y0, y1) in &ys {
                let cell = Bounds::new(x0, y0, x1, y1);
                let mut parts = vec![cell];
                if let Some(rv) = &river {
                    let (a0, a1, b0, b1) = if rv.vertical {
                        (y0, y1, x0, x1)
                    } else {
                        (x0, x1, y0, y1)
                    };
                    let (lo, hi) = rv.water_extent(a0, a1);
                    if hi > b0 && lo < b1 {
                        self.riverside(cell, rv);
                        parts.clear();
                        let mk = |c0: f64, c1: f64| {
                            if rv.vertical {
                                Bounds::new(c0, a0, c1, a1)
                            } else {
                                Bounds::new(a0, c0, a1, c1)
                            }
                        };
                        if b1 - (hi + 14.0) >= 40.0 {
                            parts.push(mk(hi + 14.0, b1));
                        }
                        if (lo - 14.0) - b0 >= 40.0 {
                            parts.push(mk(b0, lo - 14.0));
                        }
                    }
                }
                for p in parts {
                    let centrality = geom::dist(p.centre(), downtown) / half;
                    self.blocks.push(Block {
                        rect: p,
                        usage: Usage::Residential,
                        centrality,
                    });
                }
            }
        }
    }

    /// Grass, a footpath and trees along the banks of a cell the river crosses.
    fn riverside(&mut self, cell: Bounds, rv: &River) {
        self.scene
            .ground
            .push((rect_outline(&cell), Ground::ParkGrass));
        let (a0, a1) = if rv.vertical {
            (cell.y_min, cell.y_max)
        } else {
            (cell.x_min, cell.x_max)
        };
        for side in [-1.0, 1.0] {
            let mut path = Vec::new();
            let mut t = a0;
            while t <= a1 {
                let c = rv.centre(t) + side * (rv.half_width + 8.0);
                let p = rv.to_world(t, c);
                if cell.contains(p) {
                    path.push(p);
                }
                t += 3.0;
            }
            if path.len() > 2 {
                self.scene.paths.push((path, 2.5));
            }
            let mut t = a0 + self.rng.random_range(0.0..6.0);
            while t < a1 {
                let off = rv.half_width + self.rng.random_range(12.0..22.0);
                let p = rv.to_world(t, rv.centre(t) + side * off);
                if cell.inset(3.0).contains(p) && self.rng.random_bool(0.75) {
                    let r = self.rng.random_range(2.5..4.5);
                    self.add_tree(p, r);
                }
                t += self.rng.random_range(6.0..12.0);
            }
        }
    }

    fn assign_land_use(&mut self) {
        for i in 0..self.blocks.len() {
            let b = &self.blocks[i];
            let area = b.rect.width() * b.rect.height();
            let c = b.centrality;
            let u: f64 = self.rng.random();
            let usage = if area < 1800.0 {
                if u < 0.5 {
                    Usage::Park
                } else {
                    Usage::Parking
                }
            } else if c < 0.32 {
                if u < 0.76 {
                    Usage::Commercial
                } else if u < 0.9 {
                    Usage::Parking
                } else {
                    Usage::Park
                }
            } else if c < 0.62 {
                if u < 0.3 {
                    Usage::Commercial
                } else if u < 0.72 {
                    Usage::Residential
                } else if u < 0.8 {
                    Usage::Parking
                } else if u < 0.9 {
                    Usage::Park
                } else if u < 0.95 {
                    Usage::School
                } else {
                    Usage::Industrial
                }
            } else if u < 0.62 {
                Usage::Residential
            } else if u < 0.77 {
                Usage::Industrial
            } else if u < 0.88 {
                Usage::Park
            } else if u < 0.96 {
                Usage::Parking
            } else {
                Usage::Sports
            };
            self.blocks[i].usage = usage;
        }
        // The plaza sits in the block nearest downtown.
        if let Some(i) = (0..self.blocks.len())
            .filter(|&i| self.blocks[i].rect.width() * self.blocks[i].rect.height() > 2500.0)
            .min_by(|&a, &b| {
                self.blocks[a]
                    .centrality
                    .total_cmp(&self.blocks[b].centrality)
            })
        {
            self.blocks[i].usage = Usage::Plaza;
        }
        let mut order: Vec<usize> = (0..self.blocks.len()).collect();
        order.shuffle(&mut self.rng);
        let need: [(Usage, usize, f64); 7] = [
            (Usage::Park, 2, 2500.0),
            (Usage::Parking, 2, 2000.0),
            (Usage::Industrial, 1, 6000.0),
            (Usage::School, 1, 7000.0),
            (Usage::Church, 1, 6000.0),
            (Usage::Sports, 1, 7000.0),
            (Usage::Stadium, 1, 14000.0),
        ];
        for (usage, count, min_area) in need {
            let have = self.blocks.iter().filter(|b| b.usage == usage).count();
            let mut missing = count.saturating_sub(have);
            for &i in &order {
                if missing == 0 {
                    break;
                }
                let b = &self.blocks[i];
                let area = b.rect.width() * b.rect.height();
                let convertible = matches!(b.usage, Usage::Residential | Usage::Commercial);
                let fits = area >= min_area
                    && b.rect.width().min(b.rect.height()) >= (min_area.sqrt() * 0.7);
                if convertible && fits {
                    self.blocks[i].usage = usage;
                    missing -= 1;
                }
            }
        }
    }

    fn fill_blocks(&mut self) {
        let blocks = self.blocks.clone();
        for b in &blocks {
            match b.usage {
                Usage::Residential => self.fill_residential(b.rect),
                Usage::Commercial => self.fill_commercial(b.rect, 1.0 - b.centrality.min(1.0)),
                Usage::Industrial => self.fill_industrial(b.rect),
                Usage::Park => self.fill_park(b.rect),
                Usage::Parking => {
                    self.fill_parking(b.rect, true);
                }
                Usage::Plaza => self.fill_plaza(b.rect),
                Usage::Sports => self.fill_sports(b.rect, true),
                Usage::School => self.fill_school(b.rect),
                Usage::Church => self.fill_church(b.rect),
                Usage::Stadium => self.fill_stadium(b.rect),
            }
        }
    }

    // -- residential ----------------------------------------------------------

    fn fill_residential(&mut self, b: Bounds) {
        let along_x = b.width() >= b.height();
        let depth = if along_x { b.height() } else { b.width() };
        if depth >= 76.0 {
            // Deep blocks get a service alley down the middle and four rows of houses.
            let alley = 5.0;
            let (first, second) = split_along(b, !along_x, 0.5);
            let (first, alley_rect, second) = if along_x {
                (
                    Bounds::new(
                        first.x_min,
                        first.y_min,
                        first.x_max,
                        first.y_max - alley / 2.0,
                    ),
                    Bounds::new(
                        b.x_min,
                        first.y_max - alley / 2.0,
                        b.x_max,
                        second.y_min + alley / 2.0,
                    ),
                    Bounds::new(
                        second.x_min,
                        second.y_min + alley / 2.0,
                        second.x_max,
                        second.y_max,
                    ),
                )
            } else {
                (
                    Bounds::new(
                        first.x_min,
                        first.y_min,
                        first.x_max - alley / 2.0,
                        first.y_max,
                    ),
                    Bounds::new(
                        first.x_max - alley / 2.0,
                        b.y_min,
                        second.x_min + alley / 2.0,
                        b.y_max,
                    ),
                    Bounds::new(
                        second.x_min + alley / 2.0,
                        second.y_min,
                        second.x_max,
                        second.y_max,
                    ),
                )
            };
            self.fill_residential(first);
            self.fill_residential(second);
            self.scene
                .ground
                .push((rect_outline(&alley_rect), Ground::Asphalt));
            return;
        }
        self.scene.ground.push((rect_outline(&b), Ground::Lawn));
        let (a0, a1) = if along_x {
            (b.x_min, b.x_max)
        } else {
            (b.y_min, b.y_max)
        };
        let rows: Vec<bool> = if depth >= 34.0 {
            vec![false, true]
        } else {
            vec![false]
        };
        let row_depth = depth / rows.len() as f64;
        // Maps (along, depth-from-street, row) to world coordinates.
        let to_world = |a: f64, d: f64, far: bool| -> Point {
            match (along_x, far) {
                (true, false) => [a, b.y_min + d],
                (true, true) => [a, b.y_max - d],
                (false, false) => [b.x_min + d, a],
                (false, true) => [b.x_max - d, a],
            }
        };
        let rect = |a0: f64, a1: f64, d0: f64, d1: f64, far: bool| -> Bounds {
            Bounds::of_points(&[to_world(a0, d0, far), to_world(a1, d1, far)])
        };
        // A water tower in the shared backyard strip of one deep block.
        if !self.water_tower_placed
            && rows.len() == 2
            && row_depth > 34.0
            && self.rng.random_bool(0.3)
        {
            self.water_tower_placed = true;
            let c = b.centre();
            let r = 6.5;
            let colour = [196, 206, 214];
            let outline = geom::circle_polygon(c, r, 32);
            let draw = self.add_building(BuildingDraw {
                parts: vec![Part::Circle { c, r }],
                outline: outline.clone(),
                height: 36.0,
                colour,
                roof: RoofKind::Dome,
                details: vec![],
                helipad: None,
            });
            let id = self.add_object(
                ObjectCategory::WaterTower,
                outline.clone(),
                36.0,
                "white",
                Shape::Round,
                Some(draw),
            );
            let attrs = self.objects[id as usize].attributes.clone();
            self.add_landmark(
                "the water tower".into(),
                LandmarkCategory::Building,
                outline,
                attrs,
                Some(id),
            );
        }
        let tower = self
            .objects
            .last()
            .filter(|o| o.category == ObjectCategory::WaterTower && b.contains(o.centroid))
            .map(|o| o.centroid);
        for &far in &rows {
            let mut a = a0 + self.rng.random_range(0.0..4.0);
            while a + 12.0 < a1 {
                let lot_w = self.rng.random_range(13.0..21.0f64).min(a1 - a);
                if lot_w < 11.0 {
                    break;
                }
                self.house_lot(a, lot_w, row_depth, far, &to_world, &rect, tower);
                a += lot_w;
            }
        }
    }

    #[allow(clippy::too_many_arguments)]
    fn house_lot(
        &mut self,
        a: f64,
        lot_w: f64,
        row_depth: f64,
        far: bool,
        to_world: &dyn Fn(f64, f64, bool) -> Point,
        rect: &dyn Fn(f64, f64, f64, f64, bool) -> Bounds,
        tower: Option<Point>,
    ) {
        if self.rng.random_bool(0.55) {
            let p = to_world(a, setback_hedge(row_depth), far);
            let q = to_world(a, row_depth - 0.3, far);
            self.scene.hedges.push((p, q, 0.7));
        }
        let setback = self.rng.random_range(4.0..7.0);
        let house_w = lot_w - self.rng.random_range(3.0..6.0);
        let house_d = self
            .rng
            .random_range(8.0..13.0f64)
            .min(row_depth - setback - 4.0);
        if house_d < 6.0 || house_w < 6.0 {
            return;
        }
        let gap = lot_w - house_w;
        let left_gap = gap * self.rng.random_range(0.25..0.75);
        let h0 = a + left_gap;
        let h1 = h0 + house_w;
        let main = rect(h0, h1, setback, setback + house_d, far);
        if let Some(t) = tower {
            if geom::dist(main.centre(), t) < 16.0 {
                return;
            }
        }
        let (roof_name, base) = *pick(&mut self.rng, HOUSE_ROOFS);
        let colour = jitter(&mut self.rng, base, 10);
        let roof = match self.rng.random_range(0..20) {
            0..=10 => RoofKind::Gable,
            11..=17 => RoofKind::Hip,
            _ => RoofKind::Flat,
        };
        let height = self.rng.random_range(6.0..10.0);
        let mut parts = vec![rect_part(&main)];
        let mut outline = rect_outline(&main);
        let mut shape = if (house_w - house_d).abs() < 1.5 {
            Shape::Square
        } else {
            Shape::Rectangular
        };
        let wing_depth = self.rng.random_range(3.5..5.5);
        if self.rng.random_bool(0.28) && setback + house_d + wing_depth + 3.0 < row_depth {
            let frac = self.rng.random_range(0.35..0.55);
            let left = self.rng.random_bool(0.5);
            let (w0, w1) = if left {
                (h0, h0 + house_w * frac)
            } else {
                (h1 - house_w * frac, h1)
            };
            let wing = rect(
                w0,
                w1,
                setback + house_d - 0.5,
                setback + house_d + wing_depth,
                far,
            );
            parts.push(rect_part(&wing));
            // L outline in local terms, then mapped.
            let d0 = setback;
            let d1 = setback + house_d;
            let d2 = setback + house_d + wing_depth;
            let local: Vec<(f64, f64)> = if left {
                vec![(h0, d0), (h1, d0), (h1, d1), (w1, d1), (w1, d2), (h0, d2)]
            } else {
                vec![(h0, d0), (h1, d0), (h1, d2), (w0, d2), (w0, d1), (h0, d1)]
            };
            outline = local.iter().map(|&(x, d)| to_world(x, d, far)).collect();
            shape = Shape::LShaped;
        }
        let draw = self.add_building(BuildingDraw {
            parts,
            outline: outline.clone(),
            height,
            colour,
            roof,
            details: vec![],
            helipad: None,
        });
        self.add_object(
            ObjectCategory::House,
            outline,
            height,
            roof_name,
            shape,
            Some(draw),
        );
        // Driveway on the wider side gap, sometimes with a car on it.
        let right_gap = gap - left_gap;
        let (dw0, dw1) = if left_gap > right_gap {
            (a + 0.5, a + left_gap - 0.5)
        } else {
            (h1 + 0.5, a + lot_w - 0.5)
        };
        if dw1 - dw0 >= 2.8 {
            let dw1 = dw0 + (dw1 - dw0).min(3.4);
            let drive = rect(dw0, dw1, -0.01, setback + 5.5, far);
            self.scene
                .ground
                .push((rect_outline(&drive), Ground::Concrete));
            if self.rng.random_bool(0.35) {
                let mid = 0.5 * (dw0 + dw1);
                let p = to_world(mid, setback - 0.5, far);
                let angle = self.across_angle(far, to_world);
                self.add_vehicle(p, angle, VehicleKind::Car);
            }
        }
        // Backyard: pool and trees.
        let back0 = setback + house_d + 2.0;
        let back1 = row_depth - 1.5;
        if back1 - back0 > 9.0 && self.rng.random_bool(0.13) {
            let pw = self.rng.random_range(3.5..5.0f64).min(house_w - 1.0);
            let pl = self.rng.random_range(6.5..9.0f64).min(back1 - back0 - 1.5);
            let px = h0 + self.rng.random_range(0.0..(house_w - pw).max(0.1));
            let pool = rect(px, px + pw, back0 + 1.0, back0 + 1.0 + pl, far);
            let poly = rect_outline(&pool);
            self.scene
                .ground
                .push((rect_outline(&pool.inset(-0.8)), Ground::Concrete));
            self.scene.pools.push(poly.clone());
            self.add_object(
                ObjectCategory::SwimmingPool,
                poly,
                0.0,
                "turquoise",
                Shape::Rectangular,
                None,
            );
        }
        let n_trees = self.rng.random_range(0..4);
        for _ in 0..n_trees {
            let r = self.rng.random_range(2.0..4.2);
            let along = a + self.rng.random_range(r..(lot_w - r).max(r + 0.1));
            let front = self.rng.random_bool(0.3);
            let d = if front {
                self.rng.random_range(1.0..(setback - 0.5).max(1.1))
            } else if back1 - back0 > 2.0 * r {
                self.rng.random_range(back0 + r * 0.6..back1)
            } else {
                continue;
            };
            let p = to_world(along, d, far);
            let house_r = rect(h0, h1, setback, setback + house_d, far);
            if house_r.inset(-r * 0.5).contains(p) {
                continue;
            }
            if self
                .scene
                .pools
                .last()
                .is_some_and(|pl| geom::point_polygon_distance(pl, p) < r)
            {
                continue;
            }
            self.add_tree(p, r);
        }
    }

    /// Heading (as a rectangle angle) of a car parked nose-to-street in a row.
    fn across_angle(&self, far: bool, to_world: &dyn Fn(f64, f64, bool) -> Point) -> f64 {
        let p0 = to_world(0.0, 0.0, far);
        let p1 = to_world(0.0, 1.0, far);
        (p1[1] - p0[1]).atan2(p1[0] - p0[0])
    }

    fn pick_vehicle_colour(&mut self) -> (&'static str, [u8; 3]) {
        let total: u32 = VEHICLE_COLOURS.iter().map(|c| c.2).sum();
        let mut x = self.rng.random_range(0..total);
        for &(name, rgb, w) in VEHICLE_COLOURS {
            if x < w {
                return (name, rgb);
            }
            x -= w;
        }
        (VEHICLE_COLOURS[0].0, VEHICLE_COLOURS[0].1)
    }

    fn add_vehicle(&mut self, c: Point, angle: f64, kind: VehicleKind) -> u32 {
        let (name, rgb, half, category) = match kind {
            VehicleKind::Car => {
                let (n, c) = self.pick_vehicle_colour();
                let l = self.rng.random_range(4.2..4.9);
                let w = self.rng.random_range(1.75..1.95);
                (n, c, [l / 2.0, w / 2.0], ObjectCategory::Car)
            }
            VehicleKind::Truck => {
                let (n, c) = *pick(
                    &mut self.rng,
                    &[
                        ("white", [230, 230, 228]),
                        ("white", [222, 224, 222]),
                        ("red", [160, 40, 36]),
                        ("blue", [44, 70, 130]),
                        ("grey", [130, 132, 134]),
                    ],
                );
                let l = self.rng.random_range(8.0..12.0);
                (n, c, [l / 2.0, 1.25], ObjectCategory::Truck)
            }
            VehicleKind::Bus => {
                let (n, c) = *pick(
                    &mut self.rng,
                    &[
                        ("yellow", [226, 178, 30]),
                        ("white", [226, 228, 226]),
                        ("red", [176, 44, 40]),
                    ],
                );
                (n, c, [6.0, 1.3], ObjectCategory::Bus)
            }
        };
        let rect = OrientedRect {
            centre: c,
            half,
            angle,
        };
        let colour = jitter(&mut self.rng, rgb, 6);
        self.scene.vehicles.push(VehicleDraw { rect, colour, kind });
        let poly = rect.corners();
        let h = match kind {
            VehicleKind::Car => 1.5,
            _ => 3.4,
        };
        self.add_object(category, poly, h, name, Shape::Rectangular, None)
    }

    // -- commercial -----------------------------------------------------------

    fn split_parcels(&mut self, b: Bounds, depth: u32, out: &mut Vec<Bounds>) {
        let can_x = b.width() > 62.0;
        let can_y = b.height() > 62.0;
        if depth >= 3 || (!can_x && !can_y) || (depth > 0 && self.rng.random_bool(0.25)) {
            out.push(b);
            return;
        }
        let split_x = if can_x && can_y {
            b.width() >= b.height()
        } else {
            can_x
        };
        let f = self.rng.random_range(0.38..0.62);
        if split_x {
            let x = b.x_min + f * b.width();
            self.split_parcels(Bounds::new(b.x_min, b.y_min, x, b.y_max), depth + 1, out);
            self.split_parcels(Bounds::new(x, b.y_min, b.x_max, b.y_max), depth + 1, out);
        } else {
            let y = b.y_min + f * b.height();
            self.split_parcels(Bounds::new(b.x_min, b.y_min, b.x_max, y), depth + 1, out);
            self.split_parcels(Bounds::new(b.x_min, y, b.x_max, b.y_max), depth + 1, out);
        }
    }

    fn fill_commercial(&mut self, b: Bounds, tallness: f64) {
        self.scene.ground.push((rect_outline(&b), Ground::Concrete));
        let mut parcels = Vec::new();
        self.split_parcels(b, 0, &mut parcels);
        for p in parcels {
            let inset = self.rng.random_range(2.5..6.0);
            let r = p.inset(inset);
            if r.width() < 14.0 || r.height() < 14.0 {
                continue;
            }
            let height = 12.0 + tallness.max(0.0) * self.rng.random_range(5.0..65.0);
            let (name, base) = *pick(&mut self.rng, FLAT_ROOFS);
            let colour = jitter(&mut self.rng, base, 8);
            let (parts, outline, shape) = self.building_shape(r, true);
            let details = self.roof_units(&outline, r);
            let draw = self.add_building(BuildingDraw {
                parts,
                outline: outline.clone(),
                height,
                colour,
                roof: RoofKind::Flat,
                details,
                helipad: None,
            });
            self.add_object(
                ObjectCategory::Building,
                outline,
                height,
                name,
                shape,
                Some(draw),
            );
            // Street trees along the parcel edge.
            if self.rng.random_bool(0.4) {
                let mut x = p.x_min + 4.0;
                while x < p.x_max - 4.0 {
                    self.add_tree([x, p.y_min + 1.6], 2.2);
                    x += self.rng.random_range(8.0..11.0);
                }
            }
        }
    }

    /// Footprint for a big building inside `r`: parts for drawing, outline and shape name.
    fn building_shape(&mut self, r: Bounds, allow_round: bool) -> (Vec<Part>, Vec<Point>, Shape) {
        let (w, h) = (r.width(), r.height());
        let squareish = (w / h).max(h / w) < 1.25;
        let roll = self.rng.random_range(0..100);
        if allow_round && squareish && roll < 8 {
            let rad = 0.5 * w.min(h);
            let c = r.centre();
            return (
                vec![Part::Circle { c, r: rad }],
                geom::circle_polygon(c, rad, 40),
                Shape::Round,
            );
        }
        if w > 28.0 && h > 28.0 && roll < 35 {
            // L: cut one corner.
            let cw = w * self.rng.random_range(0.35..0.6);
            let ch = h * self.rng.random_range(0.35..0.6);
            let corner = self.rng.random_range(0..4);
            let (x0, y0, x1, y1) = (r.x_min, r.y_min, r.x_max, r.y_max);
            let outline = match corner {
                0 => vec![
                    [x0 + cw, y0],
                    [x1, y0],
                    [x1, y1],
                    [x0, y1],
                    [x0, y0 + ch],
                    [x0 + cw, y0 + ch],
                ],
                1 => vec![
                    [x0, y0],
                    [x1 - cw, y0],
                    [x1 - cw, y0 + ch],
                    [x1, y0 + ch],
                    [x1, y1],
                    [x0, y1],
                ],
                2 => vec![
                    [x0, y0],
                    [x1, y0],
                    [x1, y1 - ch],
                    [x1 - cw, y1 - ch],
                    [x1 - cw, y1],
                    [x0, y1],
                ],
                _ => vec![
                    [x0, y0],
                    [x1, y0],
                    [x1, y1],
                    [x0 + cw, y1],
                    [x0 + cw, y1 - ch],
                    [x0, y1 - ch],
                ],
            };
            let parts = match corner {
                0 => vec![
                    Bounds::new(x0, y0 + ch, x1, y1),
                    Bounds::new(x0 + cw, y0, x1, y0 + ch),
                ],
                1 => vec![
                    Bounds::new(x0, y0 + ch, x1, y1),
                    Bounds::new(x0, y0, x1 - cw, y0 + ch),
                ],
                2 => vec![
                    Bounds::new(x0, y0, x1, y1 - ch),
                    Bounds::new(x0, y1 - ch, x1 - cw, y1),
                ],
                _ => vec![
                    Bounds::new(x0, y0, x1, y1 - ch),
                    Bounds::new(x0 + cw, y1 - ch, x1, y1),
                ],
            };
            return (
                parts.iter().map(rect_part).collect(),
                outline,
                Shape::LShaped,
            );
        }
        if w > 40.0 && h > 40.0 && roll < 50 {
            // U: a courtyard notch in the middle of one side.
            let (x0, y0, x1, y1) = (r.x_min, r.y_min, r.x_max, r.y_max);
            let side = self.rng.random_range(0..4);
            let arm = 0.3;
            let notch = 0.55;
            let (outline, parts) = if side % 2 == 0 {
                let ax = w * arm;
                let ny = h * notch;
                let (ny0, ny1) = if side == 0 {
                    (y0, y0 + ny)
                } else {
                    (y1 - ny, y1)
                };
                let base = if side == 0 {
                    Bounds::new(x0, y0 + ny, x1, y1)
                } else {
                    Bounds::new(x0, y0, x1, y1 - ny)
                };
                let outline = if side == 0 {
                    vec![
                        [x0, y0],
                        [x0 + ax, y0],
                        [x0 + ax, ny1],
                        [x1 - ax, ny1],
                        [x1 - ax, y0],
                        [x1, y0],
                        [x1, y1],
                        [x0, y1],
                    ]
                } else {
                    vec![
                        [x0, y0],
                        [x1, y0],
                        [x1, y1],
                        [x1 - ax, y1],
                        [x1 - ax, ny0],
                        [x0 + ax, ny0],
                        [x0 + ax, y1],
                        [x0, y1],
                    ]
                };
                (
                    outline,
                    vec![
                        base,
                        Bounds::new(x0, ny0, x0 + ax, ny1),
                        Bounds::new(x1 - ax, ny0, x1, ny1),
                    ],
                )
            } else {
                let ay = h * arm;
                let nx = w * notch;
                let (nx0, nx1) = if side == 1 {
                    (x1 - nx, x1)
                } else {
                    (x0, x0 + nx)
                };
                let base = if side == 1 {
                    Bounds::new(x0, y0, x1 - nx, y1)
                } else {
                    Bounds::new(x0 + nx, y0, x1, y1)
                };
                let outline = if side == 1 {
                    vec![
                        [x0, y0],
                        [x1, y0],
                        [x1, y0 + ay],
                        [nx0, y0 + ay],
                        [nx0, y1 - ay],
                        [x1, y1 - ay],
                        [x1, y1],
                        [x0, y1],
                    ]
                } else {
                    vec![
                        [x0, y0],
                        [x1, y0],
                        [x1, y1],
                        [x0, y1],
                        [x0, y1 - ay],
                        [nx1, y1 - ay],
                        [nx1, y0 + ay],
                        [x0, y0 + ay],
                    ]
                };
                (
                    outline,
                    vec![
                        base,
                        Bounds::new(nx0, y0, nx1, y0 + ay),
                        Bounds::new(nx0, y1 - ay, nx1, y1),
                    ],
                )
            };
            return (
                parts.iter().map(rect_part).collect(),
                outline,
                Shape::UShaped,
            );
        }
        let shape = if squareish && (w / h).max(h / w) < 1.12 {
            Shape::Square
        } else {
            Shape::Rectangular
        };
        (vec![rect_part(&r)], rect_outline(&r), shape)
    }

    /// Rooftop machinery boxes that lie inside the outline.
    fn roof_units(&mut self, outline: &[Point], r: Bounds) -> Vec<OrientedRect> {
        let mut out = Vec::new();
        let n = self.rng.random_range(0..7);
        for _ in 0..n {
            let w = self.rng.random_range(1.5..4.5);
            let h = self.rng.random_range(1.5..4.0);
            if r.width() < w + 4.0 || r.height() < h + 4.0 {
                continue;
            }
            let c = [
                self.rng.random_range(r.x_min + w..r.x_max - w),
                self.rng.random_range(r.y_min + h..r.y_max - h),
            ];
            let rect = OrientedRect {
                centre: c,
                half: [w / 2.0, h / 2.0],
                angle: 0.0,
            };
            if rect.corners().iter().all(|p| {
                geom::point_polygon_distance(outline, *p) == 0.0
                    && geom::polygon_contains(outline, *p)
            }) {
                out.push(rect);
            }
        }
        out
    }

    // -- industrial -------------------------------------------------------------

    fn fill_industrial(&mut self, b: Bounds) {
        self.scene.ground.push((rect_outline(&b), Ground::Gravel));
        let along_x = b.width() >= b.height();
        let n = if (if along_x { b.height() } else { b.width() }) > 90.0 {
            2
        } else {
            1
        };
        for k in 0..n {
            let strip = if along_x {
                let h = b.height() / n as f64;
                Bounds::new(
                    b.x_min,
                    b.y_min + h * k as f64,
                    b.x_max,
                    b.y_min + h * (k + 1) as f64,
                )
            } else {
                let w = b.width() / n as f64;
                Bounds::new(
                    b.x_min + w * k as f64,
                    b.y_min,
                    b.x_min + w * (k + 1) as f64,
                    b.y_max,
                )
            };
            let s = strip.inset(4.0);
            if s.width() < 20.0 || s.height() < 20.0 {
                continue;
            }
            let frac = self.rng.random_range(0.55..0.75);
            let first = self.rng.random_bool(0.5);
            let (wh, yard) = if along_x {
                let x = if first {
                    s.x_min + s.width() * frac
                } else {
                    s.x_max - s.width() * frac
                };
                if first {
                    (
                        Bounds::new(s.x_min, s.y_min, x, s.y_max),
                        Bounds::new(x + 3.0, s.y_min, s.x_max, s.y_max),
                    )
                } else {
                    (
                        Bounds::new(x, s.y_min, s.x_max, s.y_max),
                        Bounds::new(s.x_min, s.y_min, x - 3.0, s.y_max),
                    )
                }
            } else {
                let y = if first {
                    s.y_min + s.height() * frac
                } else {
                    s.y_max - s.height() * frac
                };
                if first {
                    (
                        Bounds::new(s.x_min, s.y_min, s.x_max, y),
                        Bounds::new(s.x_min, y + 3.0, s.x_max, s.y_max),
                    )
                } else {
                    (
                        Bounds::new(s.x_min, y, s.x_max, s.y_max),
                        Bounds::new(s.x_min, s.y_min, s.x_max, y - 3.0),
                    )
                }
            };
            let (name, base) = *pick(&mut self.rng, INDUSTRIAL_ROOFS);
            let colour = jitter(&mut self.rng, base, 6);
            let height = self.rng.random_range(8.0..14.0);
            let outline = rect_outline(&wh);
            let draw = self.add_building(BuildingDraw {
                parts: vec![rect_part(&wh)],
                outline: outline.clone(),
                height,
                colour,
                roof: RoofKind::Ribbed,
                details: vec![],
                helipad: None,
            });
            let shape = if (wh.width() / wh.height()).max(wh.height() / wh.width()) < 1.12 {
                Shape::Square
            } else {
                Shape::Rectangular
            };
            self.add_object(
                ObjectCategory::Warehouse,
                outline,
                height,
                name,
                shape,
                Some(draw),
            );
            if yard.width() > 10.0 && yard.height() > 10.0 {
                self.scene
                    .ground
                    .push((rect_outline(&yard), Ground::Asphalt));
                self.fill_yard(yard);
            }
        }
    }

    fn fill_yard(&mut self, yard: Bounds) {
        let roll = self.rng.random_range(0..3);
        let along_x = yard.width() >= yard.height();
        if roll == 0 && yard.width() > 24.0 && yard.height() > 24.0 {
            // Storage tanks.
            let r = self
                .rng
                .random_range(5.0..9.0f64)
                .min(0.5 * yard.width().min(yard.height()) - 2.0);
            let mut x = yard.x_min + r + 2.0;
            while x + r + 2.0 <= yard.x_max {
                let mut y = yard.y_min + r + 2.0;
                while y + r + 2.0 <= yard.y_max {
                    if self.rng.random_bool(0.8) {
                        let c = [x, y];
                        let outline = geom::circle_polygon(c, r, 32);
                        let h = self.rng.random_range(9.0..16.0);
                        let (name, col) = *pick(
                            &mut self.rng,
                            &[
                                ("white", [222, 222, 218]),
                                ("grey", [170, 172, 174]),
                                ("green", [110, 140, 110]),
                            ],
                        );
                        let draw = self.add_building(BuildingDraw {
                            parts: vec![Part::Circle { c, r }],
                            outline: outline.clone(),
                            height: h,
                            colour: col,
                            roof: RoofKind::Dome,
                            details: vec![],
                            helipad: None,
                        });
                        self.add_object(
                            ObjectCategory::StorageTank,
                            outline,
                            h,
                            name,
                            Shape::Round,
                            Some(draw),
                        );
                    }
                    y += 2.0 * r + 4.0;
                }
                x += 2.0 * r + 4.0;
            }
        } else if roll == 1 {
            // Rows of shipping containers.
            let (len, wid) = if self.rng.random_bool(0.5) {
                (12.2, 2.44)
            } else {
                (6.1, 2.44)
            };
            let mut row = 0.0;
            let depth = if along_x { yard.height() } else { yard.width() };
            while row + wid + 2.0 < depth {
                let mut s = 2.0;
                let length = if along_x { yard.width() } else { yard.height() };
                while s + len + 2.0 < length {
                    if self.rng.random_bool(0.8) {
                        let (cx, cy, angle) = if along_x {
                            (
                                yard.x_min + s + len / 2.0,
                                yard.y_min + 2.0 + row + wid / 2.0,
                                0.0,
                            )
                        } else {
                            (
                                yard.x_min + 2.0 + row + wid / 2.0,
                                yard.y_min + s + len / 2.0,
                                std::f64::consts::FRAC_PI_2,
                            )
                        };
                        let rect = OrientedRect {
                            centre: [cx, cy],
                            half: [len / 2.0, wid / 2.0],
                            angle,
                        };
                        let (name, col) = *pick(&mut self.rng, CONTAINER_COLOURS);
                        let colour = jitter(&mut self.rng, col, 8);
                        let outline = rect.corners();
                        let draw = self.add_building(BuildingDraw {
                            parts: vec![Part::Rect(rect)],
                            outline: outline.clone(),
                            height: 2.6,
                            colour,
                            roof: RoofKind::Ribbed,
                            details: vec![],
                            helipad: None,
                        });
                        self.add_object(
                            ObjectCategory::Container,
                            outline,
                            2.6,
                            name,
                            Shape::Rectangular,
                            Some(draw),
                        );
                    }
                    s += len + 0.6;
                }
                row += wid + if self.rng.random_bool(0.5) { 0.4 } else { 4.0 };
            }
        } else {
            // Parked trucks.
            let n = self.rng.random_range(2..6);
            let length = if along_x { yard.width() } else { yard.height() };
            for i in 0..n {
                let s = 6.0 + i as f64 * 4.5;
                if s + 3.0 > length {
                    break;
                }
                let (c, angle) = if along_x {
                    (
                        [yard.x_min + s, yard.center_y()],
                        std::f64::consts::FRAC_PI_2,
                    )
                } else {
                    ([yard.center_x(), yard.y_min + s], 0.0)
                };
                if yard.inset(1.0).contains(c) {
                    self.add_vehicle(c, angle, VehicleKind::Truck);
                }
            }
        }
    }

    // -- parks, lots, plazas, sports ----------------------------------------------

    fn fill_park(&mut self, b: Bounds) {
        self.scene
            .ground
            .push((rect_outline(&b), Ground::ParkGrass));
        let mut pond: Option<Vec<Point>> = None;
        if b.width() > 60.0 && b.height() > 60.0 && self.rng.random_bool(0.45) {
            let rx = self.rng.random_range(10.0..(b.width() * 0.28));
            let ry = self.rng.random_range(8.0..(b.height() * 0.25));
            let c = [
                self.rng
                    .random_range(b.x_min + rx + 8.0..b.x_max - rx - 8.0),
                self.rng
                    .random_range(b.y_min + ry + 8.0..b.y_max - ry - 8.0),
            ];
            let poly: Vec<Point> = (0..48)
                .map(|i| {
                    let a = i as f64 / 48.0 * std::f64::consts::TAU;
                    let wobble =
                        1.0 + 0.12 * (3.0 * a + c[0]).sin() + 0.07 * (5.0 * a + c[1]).cos();
                    [c[0] + rx * wobble * a.cos(), c[1] + ry * wobble * a.sin()]
                })
                .collect();
            self.scene.ponds.push(poly.clone());
            pond = Some(poly);
        }
        // Footpaths: curves between edge midpoints through an interior point.
        let mids = [
            [b.center_x(), b.y_min],
            [b.x_max, b.center_y()],
            [b.center_x(), b.y_max],
            [b.x_min, b.center_y()],
        ];
        let hub = [
            b.x_min + b.width() * self.rng.random_range(0.35..0.65),
            b.y_min + b.height() * self.rng.random_range(0.35..0.65),
        ];
        let n_paths = self.rng.random_range(2..5);
        let mut paths = Vec::new();
        for k in 0..n_paths {
            let end = mids[(k + self.rng.random_range(0..4)) % 4];
            let ctrl = [
                0.5 * (hub[0] + end[0]) + self.rng.random_range(-12.0..12.0),
                0.5 * (hub[1] + end[1]) + self.rng.random_range(-12.0..12.0),
            ];
            let pts: Vec<Point> = (0..=24)
                .map(|i| {
                    let t = i as f64 / 24.0;
                    let u = 1.0 - t;
                    [
                        u * u * hub[0] + 2.0 * u * t * ctrl[0] + t * t * end[0],
                        u * u * hub[1] + 2.0 * u * t * ctrl[1] + t * t * end[1],
                    ]
                })
                .collect();
            paths.push(pts.clone());
            self.scene.paths.push((pts, 2.6));
        }
        let area = b.width() * b.height();
        let attempts = (area / 55.0) as usize;
        let seed = self.rng.random::<u64>();
        for _ in 0..attempts {
            let p = [
                self.rng.random_range(b.x_min + 2.0..b.x_max - 2.0),
                self.rng.random_range(b.y_min + 2.0..b.y_max - 2.0),
            ];
            if noise::fbm(p[0], p[1], 35.0, seed) < 0.5 {
                continue;
            }
            let r = self.rng.random_range(2.5..5.5);
            let near_path = paths.iter().any(|pts| {
                pts.windows(2)
                    .any(|w| geom::point_segment_distance(p, w[0], w[1]) < r + 1.5)
            });
            let in_pond = pond
                .as_ref()
                .is_some_and(|pl| geom::point_polygon_distance(pl, p) < r + 3.0);
            let crowded = self
                .scene
                .trees
                .iter()
                .rev()
                .take(60)
                .any(|t| geom::dist(t.c, p) < (t.r + r) * 0.75);
            if !near_path && !in_pond && !crowded {
                self.add_tree(p, r);
            }
        }
        if self.rng.random_bool(0.3) {
            let c = hub;
            let r = self.rng.random_range(4.0..6.5);
            let outline = geom::circle_polygon(c, r, 24);
            let draw = self.add_building(BuildingDraw {
                parts: vec![Part::Circle { c, r }],
                outline: outline.clone(),
                height: 4.0,
                colour: [150, 92, 70],
                roof: RoofKind::Dome,
                details: vec![],
                helipad: None,
            });
            self.add_object(
                ObjectCategory::Pavilion,
                outline,
                4.0,
                "brown",
                Shape::Round,
                Some(draw),
            );
        }
        if let Some(name) = self.fresh_name(names::PARK_NAMES) {
            let attrs = Attributes {
                colour: "green".into(),
                shape: Shape::Rectangular,
                size: if area > 12000.0 {
                    SizeClass::Large
                } else {
                    SizeClass::Medium
                },
            };
            self.add_landmark(
                name.clone(),
                LandmarkCategory::Park,
                rect_outline(&b),
                attrs,
                None,
            );
            if let Some(pl) = pond {
                let attrs = Attributes {
                    colour: "dark blue".into(),
                    shape: Shape::Oval,
                    size: SizeClass::Small,
                };
                self.add_landmark(
                    format!("the pond in {name}"),
                    LandmarkCategory::Water,
                    pl,
                    attrs,
                    None,
                );
            }
        }
    }

    fn nearest_road_name(&self, p: Point) -> String {
        self.roads
            .iter()
            .map(|r| {
                let d = if r.vertical {
                    (p[0] - r.centre).abs()
                } else {
                    (p[1] - r.centre).abs()
                };
                (d, &r.name)
            })
            .min_by(|a, b| a.0.total_cmp(&b.0))
            .map(|(_, n)| n.clone())
            .unwrap_or_else(|| "Main Street".into())
    }

    /// Fills a parking lot; returns the landmark id when it is named.
    fn fill_parking(&mut self, b: Bounds, named: bool) -> Option<u32> {
        self.scene.ground.push((rect_outline(&b), Ground::Asphalt));
        let along_x = b.width() >= b.height();
        let (len, depth) = if along_x {
            (b.width(), b.height())
        } else {
            (b.height(), b.width())
        };
        let occupancy = self.rng.random_range(0.4..0.9);
        // Rows: stall(5) aisle(6.5) stall(5), repeated, with 1.5 m margins.
        let mut d = 1.5;
        let mut rows: Vec<(f64, bool)> = Vec::new(); // (row start depth, aisle is beyond)
        while d + 16.5 <= depth - 1.5 {
            rows.push((d, true));
            rows.push((d + 11.5, false));
            d += 17.5;
        }
        if rows.is_empty() && depth > 9.0 {
            rows.push((1.5, true));
        }
        let map = |a: f64, dd: f64| -> Point {
            if along_x {
                [b.x_min + a, b.y_min + dd]
            } else {
                [b.x_min + dd, b.y_min + a]
            }
        };
        for &(d0, facing_up) in &rows {
            let mut a = 2.0;
            while a + 2.6 <= len - 2.0 {
                let l0 = map(a, d0);
                let l1 = map(a, d0 + 5.0);
                self.scene.lines.push((l0, l1, 0.18));
                if self.rng.random_bool(occupancy) {
                    let c = map(a + 1.3, d0 + 2.5);
                    let base = if along_x {
                        std::f64::consts::FRAC_PI_2
                    } else {
                        0.0
                    };
                    let angle = base + if facing_up { 0.0 } else { std::f64::consts::PI };
                    self.add_vehicle(c, angle, VehicleKind::Car);
                }
                a += 2.6;
            }
            let l0 = map(a, d0);
            let l1 = map(a, d0 + 5.0);
            self.scene.lines.push((l0, l1, 0.18));
        }
        if self.rng.random_bool(0.5) {
            let mut a = 4.0;
            while a < len - 4.0 {
                let p = map(a, depth - 0.8);
                if depth - 0.8 > rows.last().map(|r| r.0 + 5.5).unwrap_or(0.0) {
                    self.add_tree(p, 2.4);
                }
                a += self.rng.random_range(9.0..13.0);
            }
        }
        if !named {
            return None;
        }
        let street = self.nearest_road_name(b.centre());
        let mut name = format!("the {street} parking lot");
        if self.used_names.contains(&name) {
            let c = b.centre();
            let side = if along_x {
                if c[1] > self.cfg.height_m / 2.0 {
                    "north"
                } else {
                    "south"
                }
            } else if c[0] > self.cfg.width_m / 2.0 {
                "east"
            } else {
                "west"
            };
            name = format!("the {side} {street} parking lot");
            let mut k = 2;
            while self.used_names.contains(&name) {
                name = format!("the {street} parking lot {k}");
                k += 1;
            }
        }
        let attrs = Attributes {
            colour: "dark grey".into(),
            shape: if (len / depth) < 1.15 {
                Shape::Square
            } else {
                Shape::Rectangular
            },
            size: if len * depth > 6000.0 {
                SizeClass::Large
            } else {
                SizeClass::Medium
            },
        };
        Some(self.add_landmark(
            name,
            LandmarkCategory::ParkingLot,
            rect_outline(&b),
            attrs,
            None,
        ))
    }

    fn fill_plaza(&mut self, b: Bounds) {
        // A whole large block of paving looks wrong: keep half for offices.
        if b.width().max(b.height()) > 95.0 {
            let along_x = b.width() >= b.height();
            let (plaza, rest) = split_along(b, along_x, 0.5);
            self.fill_commercial(rest, 0.8);
            return self.fill_plaza(plaza);
        }
        self.scene.ground.push((rect_outline(&b), Ground::Tiles));
        let c = b.centre();
        let r = self
            .rng
            .random_range(5.0..8.5f64)
            .min(0.2 * b.width().min(b.height()));
        self.scene.fountains.push((c, r));
        let outline = geom::circle_polygon(c, r, 32);
        let fid = self.add_object(
            ObjectCategory::Fountain,
            outline,
            1.0,
            "blue",
            Shape::Round,
            None,
        );
        let mut x = b.x_min + 5.0;
        while x <= b.x_max - 5.0 {
            self.add_tree([x, b.y_min + 5.0], 2.6);
            self.add_tree([x, b.y_max - 5.0], 2.6);
            x += 9.0;
        }
        let name = self
            .fresh_name(names::PLAZA_NAMES)
            .unwrap_or_else(|| "the Plaza".into());
        let attrs = Attributes {
            colour: "beige".into(),
            shape: Shape::Square,
            size: SizeClass::Medium,
        };
        self.add_landmark(
            name.clone(),
            LandmarkCategory::Plaza,
            rect_outline(&b),
            attrs,
            None,
        );
        let fattrs = self.objects[fid as usize].attributes.clone();
        let outline = self.objects[fid as usize].polygon.clone();
        self.add_landmark(
            format!("the fountain in {name}"),
            LandmarkCategory::Water,
            outline,
            fattrs,
            Some(fid),
        );
    }

    /// A soccer pitch with a running track, or a row of tennis courts.
    fn fill_sports(&mut self, b: Bounds, named: bool) {
        self.scene.ground.push((rect_outline(&b), Ground::Lawn));
        let along_x = b.width() >= b.height();
        let (len, wid) = if along_x {
            (b.width(), b.height())
        } else {
            (b.height(), b.width())
        };
        let c = b.centre();
        let mut object = None;
        if len >= 100.0 && wid >= 62.0 {
            let fl = (len - 26.0).min(105.0);
            let fw = (wid - 16.0).min(68.0);
            let track_w = 7.0;
            // Track: a stadium shape around the pitch.
            let tl = fl / 2.0 + track_w;
            let tw = fw / 2.0 + track_w;
            let outer = stadium_shape(c, tl, tw, along_x);
            let inner = stadium_shape(c, tl - track_w, tw - track_w, along_x);
            self.scene.ground.push((outer, Ground::Track));
            self.scene.ground.push((inner, Ground::Turf));
            let field = if along_x {
                Bounds::new(
                    c[0] - fl / 2.0 + 4.0,
                    c[1] - fw / 2.0 + 2.0,
                    c[0] + fl / 2.0 - 4.0,
                    c[1] + fw / 2.0 - 2.0,
                )
            } else {
                Bounds::new(
                    c[0] - fw / 2.0 + 2.0,
                    c[1] - fl / 2.0 + 4.0,
                    c[0] + fw / 2.0 - 2.0,
                    c[1] + fl / 2.0 - 4.0,
                )
            };
            self.scene.courts.push(Court {
                rect: field,
                kind: CourtKind::Soccer,
            });
            object = Some(self.add_object(
                ObjectCategory::SoccerField,
                rect_outline(&field),
                0.0,
                "green",
                Shape::Rectangular,
                None,
            ));
        } else {
            let (surface_name, surface) = *pick(
                &mut self.rng,
                &[
                    ("green", [64, 120, 86]),
                    ("blue", [52, 92, 150]),
                    ("red", [168, 84, 60]),
                ],
            );
            let cw = 18.0;
            let cl = 36.0;
            let n = ((if along_x { b.width() } else { b.height() }) - 6.0) / (cw + 1.0);
            let n = (n.floor() as usize).min(6);
            if wid < cl + 4.0 {
                return;
            }
            for k in 0..n {
                let off = 3.0 + k as f64 * (cw + 1.0);
                let rect = if along_x {
                    Bounds::new(
                        b.x_min + off,
                        c[1] - cl / 2.0,
                        b.x_min + off + cw,
                        c[1] + cl / 2.0,
                    )
                } else {
                    Bounds::new(
                        c[0] - cl / 2.0,
                        b.y_min + off,
                        c[0] + cl / 2.0,
                        b.y_min + off + cw,
                    )
                };
                self.scene.courts.push(Court {
                    rect,
                    kind: CourtKind::Tennis(surface),
                });
                let id = self.add_object(
                    ObjectCategory::TennisCourt,
                    rect_outline(&rect),
                    0.0,
                    surface_name,
                    Shape::Rectangular,
                    None,
                );
                object.get_or_insert(id);
            }
        }
        if named {
            if let Some(name) = self.fresh_name(names::SPORTS_NAMES) {
                let attrs = Attributes {
                    colour: "green".into(),
                    shape: Shape::Rectangular,
                    size: SizeClass::Large,
                };
                self.add_landmark(
                    name,
                    LandmarkCategory::SportsField,
                    rect_outline(&b),
                    attrs,
                    None,
                );
            }
        }
        let _ = object;
    }

    fn fill_school(&mut self, b: Bounds) {
        self.scene.ground.push((rect_outline(&b), Ground::Lawn));
        let along_x = b.width() >= b.height();
        let (bld, rest) = split_along(b, along_x, 0.45);
        let r = bld.inset(5.0);
        let (parts, outline, shape) = self.building_shape(r, false);
        let (cname, base) = *pick(&mut self.rng, FLAT_ROOFS);
        let colour = jitter(&mut self.rng, base, 6);
        let details = self.roof_units(&outline, r);
        let height = self.rng.random_range(9.0..14.0);
        let draw = self.add_building(BuildingDraw {
            parts,
            outline: outline.clone(),
            height,
            colour,
            roof: RoofKind::Flat,
            details,
            helipad: None,
        });
        let id = self.add_object(
            ObjectCategory::School,
            outline.clone(),
            height,
            cname,
            shape,
            Some(draw),
        );
        if let Some(name) = self.fresh_name(names::SCHOOL_NAMES) {
            let attrs = self.objects[id as usize].attributes.clone();
            self.add_landmark(name, LandmarkCategory::Building, outline, attrs, Some(id));
        }
        let (field, lot) = split_along(rest, along_x, 0.7);
        self.fill_sports(field, false);
        self.fill_parking(lot.inset(2.0), false);
    }

    fn fill_church(&mut self, b: Bounds) {
        self.scene.ground.push((rect_outline(&b), Ground::Lawn));
        let along_x = b.width() >= b.height();
        let (site, lot) = split_along(b, along_x, 0.55);
        let c = site.centre();
        let nave_l = (if along_x { site.width() } else { site.height() } - 16.0).min(44.0);
        let nave_w = self.rng.random_range(12.0..15.0);
        let tr_l = nave_w * 2.1;
        let tr_w = nave_w * 0.8;
        let tr_pos = 0.18 * nave_l;
        let (nave, transept) = if along_x {
            (
                Bounds::new(
                    c[0] - nave_l / 2.0,
                    c[1] - nave_w / 2.0,
                    c[0] + nave_l / 2.0,
                    c[1] + nave_w / 2.0,
                ),
                Bounds::new(
                    c[0] + tr_pos - tr_w / 2.0,
                    c[1] - tr_l / 2.0,
                    c[0] + tr_pos + tr_w / 2.0,
                    c[1] + tr_l / 2.0,
                ),
            )
        } else {
            (
                Bounds::new(
                    c[0] - nave_w / 2.0,
                    c[1] - nave_l / 2.0,
                    c[0] + nave_w / 2.0,
                    c[1] + nave_l / 2.0,
                ),
                Bounds::new(
                    c[0] - tr_l / 2.0,
                    c[1] + tr_pos - tr_w / 2.0,
                    c[0] + tr_l / 2.0,
                    c[1] + tr_pos + tr_w / 2.0,
                ),
            )
        };
        let outline = cross_outline(&nave, &transept, along_x);
        let (cname, base) = *pick(
            &mut self.rng,
            &[
                ("dark grey", [74, 78, 86]),
                ("red", [150, 62, 50]),
                ("green", [88, 128, 110]),
                ("grey", [120, 122, 126]),
            ],
        );
        let colour = jitter(&mut self.rng, base, 5);
        let draw = self.add_building(BuildingDraw {
            parts: vec![rect_part(&nave), rect_part(&transept)],
            outline: outline.clone(),
            height: 16.0,
            colour,
            roof: RoofKind::Gable,
            details: vec![],
            helipad: None,
        });
        let id = self.add_object(
            ObjectCategory::Church,
            outline.clone(),
            16.0,
            cname,
            Shape::CrossShaped,
            Some(draw),
        );
        if let Some(name) = self.fresh_name(names::CHURCH_NAMES) {
            let attrs = self.objects[id as usize].attributes.clone();
            self.add_landmark(name, LandmarkCategory::Building, outline, attrs, Some(id));
        }
        for k in 0..4 {
            let p = [
                site.x_min + 4.0 + (k as f64) * (site.width() - 8.0) / 3.0,
                site.y_min + 4.0,
            ];
            self.add_tree(p, 3.0);
        }
        self.fill_parking(lot.inset(3.0), false);
    }

    fn fill_stadium(&mut self, b: Bounds) {
        self.scene.ground.push((rect_outline(&b), Ground::Asphalt));
        let c = b.centre();
        let rx = 0.42 * b.width();
        let ry = 0.42 * b.height();
        let outline = geom::ellipse_polygon(c, rx, ry, 64);
        let draw = self.add_building(BuildingDraw {
            parts: vec![Part::Poly(outline.clone())],
            outline: outline.clone(),
            height: 24.0,
            colour: [206, 208, 210],
            roof: RoofKind::Stadium {
                rx: rx * 0.66,
                ry: ry * 0.6,
            },
            details: vec![],
            helipad: None,
        });
        let id = self.add_object(
            ObjectCategory::Stadium,
            outline.clone(),
            24.0,
            "white",
            Shape::Oval,
            Some(draw),
        );
        // Cars parked in the corners around the bowl.
        for (sx, sy) in [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)] {
            let corner = [
                c[0] + sx * (b.width() / 2.0 - 9.0),
                c[1] + sy * (b.height() / 2.0 - 6.0),
            ];
            for k in 0..6 {
                if self.rng.random_bool(0.7) {
                    let p = [corner[0] - sx * k as f64 * 2.7, corner[1]];
                    self.add_vehicle(p, std::f64::consts::FRAC_PI_2, VehicleKind::Car);
                }
            }
        }
        if let Some(name) = self.fresh_name(names::STADIUM_NAMES) {
            let attrs = self.objects[id as usize].attributes.clone();
            self.add_landmark(name, LandmarkCategory::Building, outline, attrs, Some(id));
        }
    }

    // -- traffic, names ------------------------------------------------------------

    fn road_vehicles(&mut self) {
        let segs = self.scene.roads.clone();
        let inters = self.scene.intersections.clone();
        for s in &segs {
            let lanes: Vec<f64> = if s.arterial {
                vec![-6.75, -2.25, 2.25, 6.75]
            } else {
                vec![-2.75, 2.75]
            };
            let (t0, t1) = if s.vertical {
                (s.rect.y_min, s.rect.y_max)
            } else {
                (s.rect.x_min, s.rect.x_max)
            };
            let centre = if s.vertical {
                s.rect.center_x()
            } else {
                s.rect.center_y()
            };
            for &off in &lanes {
                let mut t = t0 + self.rng.random_range(5.0..40.0);
                while t < t1 - 5.0 {
                    let p = if s.vertical {
                        [centre + off, t]
                    } else {
                        [t, centre + off]
                    };
                    let near_crossing = inters.iter().any(|r| r.inset(-7.0).contains(p));
                    if !near_crossing {
                        // Right-hand traffic.
                        let angle = match (s.vertical, off > 0.0) {
                            (true, true) => std::f64::consts::FRAC_PI_2,
                            (true, false) => -std::f64::consts::FRAC_PI_2,
                            (false, true) => std::f64::consts::PI,
                            (false, false) => 0.0,
                        };
                        let roll = self.rng.random_range(0..100);
                        let kind = if roll < 88 {
                            VehicleKind::Car
                        } else if roll < 96 {
                            VehicleKind::Truck
                        } else {
                            VehicleKind::Bus
                        };
                        self.add_vehicle(p, angle, kind);
                    }
                    t += self.rng.random_range(14.0..75.0);
                }
            }
        }
    }

    /// Gives civic names to distinctive large buildings and names the largest warehouses.
    fn name_buildings(&mut self) {
        let mut candidates: Vec<(f64, u32)> = self
            .objects
            .iter()
            .filter(|o| o.category == ObjectCategory::Building && o.landmark_id.is_none())
            .map(|o| {
                let a = geom::area(&o.polygon);
                let rarity = match o.attributes.shape {
                    Shape::Round => 3.0,
                    Shape::UShaped => 2.0,
                    Shape::LShaped => 1.2,
                    _ => 1.0,
                };
                (a.sqrt() * rarity + o.height_m * 0.5, o.id)
            })
            .filter(|(s, _)| *s > 30.0)
            .collect();
        candidates.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
        let mut chosen: Vec<u32> = Vec::new();
        for (_, id) in candidates {
            if chosen.len() >= 7 {
                break;
            }
            let c = self.objects[id as usize].centroid;
            if chosen
                .iter()
                .all(|&o| geom::dist(self.objects[o as usize].centroid, c) > 110.0)
            {
                chosen.push(id);
            }
        }
        for id in chosen {
            let Some(name) = self.fresh_name(names::CIVIC_BUILDING_NAMES) else {
                break;
            };
            if name.contains("Hospital") || name.contains("Medical") {
                if let Some(d) = self.object_draw[id as usize] {
                    let b = Bounds::of_points(&self.scene.buildings[d].outline);
                    let p = b.centre();
                    if geom::polygon_contains(&self.scene.buildings[d].outline, p) {
                        self.scene.buildings[d].helipad = Some(p);
                        self.scene.buildings[d].details.clear();
                    }
                }
            }
            let o = &self.objects[id as usize];
            let (poly, attrs) = (o.polygon.clone(), o.attributes.clone());
            self.add_landmark(name, LandmarkCategory::Building, poly, attrs, Some(id));
        }
        let mut warehouses: Vec<(f64, u32)> = self
            .objects
            .iter()
            .filter(|o| o.category == ObjectCategory::Warehouse)
            .map(|o| (geom::area(&o.polygon), o.id))
            .collect();
        warehouses.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
        for (_, id) in warehouses.into_iter().take(2) {
            let Some(name) = self.fresh_name(names::INDUSTRIAL_NAMES) else {
                break;
            };
            let o = &self.objects[id as usize];
            let (poly, attrs) = (o.polygon.clone(), o.attributes.clone());
            self.add_landmark(name, LandmarkCategory::Building, poly, attrs, Some(id));
        }
    }

    fn road_and_river_landmarks(&mut self) {
        let roads = self.roads.clone();
        for r in &roads {
            let lo = r.segments.iter().map(|s| s.0).fold(f64::INFINITY, f64::min);
            let hi = r
                .segments
                .iter()
                .map(|s| s.1)
                .fold(f64::NEG_INFINITY, f64::max);
            if !lo.is_finite() {
                continue;
            }
            let rect = Self::road_rect(r, (lo, hi), 0.0);
            let attrs = Attributes {
                colour: "dark grey".into(),
                shape: Shape::Rectangular,
                size: if r.arterial {
                    SizeClass::Large
                } else {
                    SizeClass::Medium
                },
            };
            self.add_landmark(
                r.name.clone(),
                LandmarkCategory::Road,
                rect_outline(&rect),
                attrs,
                None,
            );
            if let Some(span) = r.bridge {
                let rect = Self::road_rect(r, span, SIDEWALK);
                let attrs = Attributes {
                    colour: "grey".into(),
                    shape: Shape::Rectangular,
                    size: SizeClass::Medium,
                };
                let base = r
                    .name
                    .rsplit_once(' ')
                    .map(|x| x.0)
                    .unwrap_or(&r.name)
                    .to_string();
                self.add_landmark(
                    format!("the {base} Bridge"),
                    LandmarkCategory::Bridge,
                    rect_outline(&rect),
                    attrs,
                    None,
                );
            }
        }
        if let Some(rv) = self.river.clone() {
            let attrs = Attributes {
                colour: "dark blue".into(),
                shape: Shape::Irregular,
                size: SizeClass::Large,
            };
            let name = format!("the {}", self.river_name);
            let poly: Vec<Point> = rv
                .polygon(0.0)
                .into_iter()
                .map(|p| {
                    [
                        p[0].clamp(0.0, self.cfg.width_m),
                        p[1].clamp(0.0, self.cfg.height_m),
                    ]
                })
                .collect();
            self.add_landmark(name, LandmarkCategory::Water, poly, attrs, None);
        }
    }

    fn finish(mut self) -> CityLayout {
        self.scene.river = self.river.take();
        let _ = self.seed;
        CityLayout {
            seed: self.seed,
            config: self.cfg,
            bounds: self.bounds,
            landmarks: self.landmarks,
            objects: self.objects,
            scene: self.scene,
        }
    }
}

/// Where side hedges between house lots start, from the street.
fn setback_hedge(row_depth: f64) -> f64 {
    (row_depth * 0.15).min(3.0)
}

fn split_along(b: Bounds, along_x: bool, frac: f64) -> (Bounds, Bounds) {
    if along_x {
        let x = b.x_min + b.width() * frac;
        (
            Bounds::new(b.x_min, b.y_min, x, b.y_max),
            Bounds::new(x, b.y_min, b.x_max, b.y_max),
        )
    } else {
        let y = b.y_min + b.height() * frac;
        (
            Bounds::new(b.x_min, b.y_min, b.x_max, y),
            Bounds::new(b.x_min, y, b.x_max, b.y_max),
        )
    }
}

/// Rounded-end rectangle (a running track's outline).
fn stadium_shape(c: Point, half_len: f64, half_wid: f64, along_x: bool) -> Vec<Point> {
    let r = half_wid;
    let straight = (half_len - r).max(0.0);
    let mut pts = Vec::new();
    for k in 0..=16 {
        let a = -std::f64::consts::FRAC_PI_2 + std::f64::consts::PI * k as f64 / 16.0;
        pts.push([straight + r * a.cos(), r * a.sin()]);
    }
    for k in 0..=16 {
        let a = std::f64::consts::FRAC_PI_2 + std::f64::consts::PI * k as f64 / 16.0;
        pts.push([-straight + r * a.cos(), r * a.sin()]);
    }
    pts.into_iter()
        .map(|[u, v]| {
            if along_x {
                [c[0] + u, c[1] + v]
            } else {
                [c[0] + v, c[1] + u]
            }
        })
        .collect()
}

/// Outline of a nave crossed by a transept (both axis-aligned).
fn cross_outline(nave: &Bounds, tr: &Bounds, along_x: bool) -> Vec<Point> {
    if along_x {
        vec![
            [nave.x_min, nave.y_min],
            [tr.x_min, nave.y_min],
            [tr.x_min, tr.y_min],
            [tr.x_max, tr.y_min],
            [tr.x_max, nave.y_min],
            [nave.x_max, nave.y_min],
            [nave.x_max, nave.y_max],
            [tr.x_max, nave.y_max],
            [tr.x_max, tr.y_max],
            [tr.x_min, tr.y_max],
            [tr.x_min, nave.y_max],
            [nave.x_min, nave.y_max],
        ]
    } else {
        vec![
            [nave.x_min, nave.y_min],
            [nave.x_max, nave.y_min],
            [nave.x_max, tr.y_min],
            [tr.x_max, tr.y_min],
            [tr.x_max, tr.y_max],
            [nave.x_max, tr.y_max],
            [nave.x_max, nave.y_max],
            [nave.x_min, nave.y_max],
            [nave.x_min, tr.y_max],
            [tr.x_min, tr.y_max],
            [tr.x_min, tr.y_min],
            [nave.x_min, tr.y_min],
        ]
    }
}

trait CentreXY {
    fn center_x(&self) -> f64;
    fn center_y(&self) -> f64;
}

impl CentreXY for Bounds {
    fn center_x(&self) -> f64 {
        0.5 * (self.x_min + self.x_max)
    }
    fn center_y(&self) -> f64 {
        0.5 * (self.y_min + self.y_max)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layout_has_the_promised_contents() {
        let l = CityLayout::generate(7, &WorldConfig::default()).unwrap();
        let cats: Vec<LandmarkCategory> = l.landmarks.iter().map(|x| x.category).collect();
        for c in [
            LandmarkCategory::Park,
            LandmarkCategory::ParkingLot,
            LandmarkCategory::Road,
            LandmarkCategory::Building,
            LandmarkCategory::Plaza,
        ] {
            assert!(cats.contains(&c), "missing landmark category {c:?}");
        }
        let objs: Vec<ObjectCategory> = l.objects.iter().map(|o| o.category).collect();
        for c in [
            ObjectCategory::House,
            ObjectCategory::Building,
            ObjectCategory::Car,
        ] {
            assert!(objs.contains(&c), "missing object category {c:?}");
        }
        let mut names: Vec<&str> = l.landmarks.iter().map(|x| x.name.as_str()).collect();
        names.sort();
        let n = names.len();
        names.dedup();
        assert_eq!(n, names.len(), "landmark names are unique");
        for (i, o) in l.objects.iter().enumerate() {
            assert_eq!(o.id as usize, i);
            assert!(geom::area(&o.polygon) > 0.0);
        }
    }

    #[test]
    fn rejects_bad_config() {
        let cfg = WorldConfig {
            metres_per_pixel: 0.0,
            ..WorldConfig::default()
        };
        assert!(CityLayout::generate(1, &cfg).is_err());
    }
}
