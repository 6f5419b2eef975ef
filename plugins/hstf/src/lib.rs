//! aeronav hstf plugin (cdylib loaded at run time through the plugin ABI): the global map of
//! AerialVLA's History Spatial-Temporal Fusion.
//!
//! Each step pastes the current bird's-eye view at its geolocation into a world-aligned canvas
//! (north up, fixed metres per pixel, bounded extent) and keeps the explored mask and its bounding
//! rectangle incrementally. It outputs R_t — the minimum bounding rectangle of explored pixels with
//! unexplored pixels zero — its AnyRes tiles at the vision input size plus a resized global view,
//! and the world → pixel transforms of each, so waypoints can be projected onto R_t and onto the
//! feature grid of its tiles. Per-step work is proportional to the new view plus the (bounded)
//! output sizes, never to the number of past steps; while R_t does not grow, to the new view plus
//! the output pixels that read it.
//!
//! The math lives in [`map`], [`anyres`], [`raster`] and [`affine`]; [`Hstf`] adapts it to the
//! plugin ABI. Tensor contracts: `plugins/README.md`.

pub mod affine;
pub mod anyres;
pub mod map;
pub mod raster;

use aeronav_plugin_sdk::{
    export_plugin, CallId, Config, Dim, Inputs, Outputs, Plugin, PluginError, PluginKind,
};
use affine::Affine;
use anyres::{select_grid, Fit, Grid, Window};
use map::{GlobalMap, MapConfig, PixelRect, ViewPose};
use raster::{Filter, RgbImage};

/// Largest canvas side in pixels (4 bytes per pixel: 256 MiB at this size).
pub const MAX_CANVAS_PX: usize = 8192;

/// What the third pose component means.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum PoseSize {
    /// The view side in metres (AVDN).
    Side,
    /// Altitude z in metres; side = `side_per_altitude · (z − ground_z)` (CityNav: 2 · (z − ground)).
    Altitude {
        side_per_altitude: f64,
        ground_z: f64,
    },
}

/// How the global view is made from R_t.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GlobalView {
    /// Aspect preserved, centred, zero padded (like the AnyRes mosaic).
    Pad,
    /// Resized to the square input size (aspect not kept).
    Stretch,
}

/// The plugin's configuration (see `plugins/README.md` for the JSON fields).
#[derive(Debug, Clone, PartialEq)]
pub struct HstfConfig {
    pub map: MapConfig,
    pub pose_size: PoseSize,
    pub tile_size: usize,
    pub grids: Vec<Grid>,
    pub feature_cells_per_tile: usize,
    pub global_view: GlobalView,
    pub resize_filter: Filter,
    pub emit_region: bool,
}

fn filter_from(name: &str) -> Filter {
    if name == "nearest" {
        Filter::Nearest
    } else {
        Filter::Bilinear
    }
}

impl HstfConfig {
    pub fn from_json(value: &serde_json::Value) -> Result<HstfConfig, PluginError> {
        let c = Config::new(value)?;
        let mpp = c.positive_f64("meters_per_pixel", 1.0)?;
        let extent = c.positive_f64("max_extent_m", 1024.0)?;
        let size_px = (extent / mpp).ceil() as usize;
        if size_px > MAX_CANVAS_PX {
            return Err(c.error(
                "max_extent_m",
                format!(
                    "{extent} m at {mpp} m/px needs a {size_px} px canvas, at most {MAX_CANVAS_PX} px are allowed"
                ),
            ));
        }
        let origin = match c.opt_f64_array("origin")? {
            None => None,
            Some(v) if v.len() == 2 => Some((v[0], v[1])),
            Some(v) => {
                return Err(c.error(
                    "origin",
                    format!(
                        "expected [x_min, y_max] (2 numbers), found {} numbers",
                        v.len()
                    ),
                ))
            }
        };
        let pose_size = match c.choice("pose_size", &["side", "altitude"], "side")? {
            "side" => PoseSize::Side,
            _ => PoseSize::Altitude {
                side_per_altitude: c.positive_f64("side_per_altitude", 2.0)?,
                ground_z: c.f64("ground_z_m", 0.0)?,
            },
        };
        // Read even when unused so that `finish` accepts them with pose_size = "side".
        let _ = c.raw("side_per_altitude");
        let _ = c.raw("ground_z_m");
        let tile_size = c.usize_in("tile_size", 224, 1, 4096)?;
        let grids = match c.opt_array("grids", |path, item| {
            let pair = item.as_array().filter(|a| a.len() == 2);
            let dims = pair.and_then(|a| {
                Some((
                    usize::try_from(a[0].as_u64()?).ok()?,
                    usize::try_from(a[1].as_u64()?).ok()?,
                ))
            });
            match dims {
                Some((rows, cols)) if rows > 0 && cols > 0 && rows * cols <= 64 => {
                    Ok(Grid { rows, cols })
                }
                _ => Err(PluginError::config(
                    path,
                    format!("expected [rows, cols] with 1 ≤ rows·cols ≤ 64, found {item}"),
                )),
            }
        })? {
            Some(g) if g.is_empty() => return Err(c.error("grids", "must not be empty")),
            Some(g) => {
                let _ = c.raw("max_tiles");
                g
            }
            None => anyres::grids_up_to(c.usize_in("max_tiles", 4, 1, 64)?),
        };
        let feature_cells_per_tile = c.usize_in("feature_cells_per_tile", 7, 1, tile_size)?;
        let global_view = match c.choice("global_view", &["pad", "stretch"], "pad")? {
            "pad" => GlobalView::Pad,
            _ => GlobalView::Stretch,
        };
        let paste = filter_from(c.choice("paste_filter", &["nearest", "bilinear"], "bilinear")?);
        let resize_filter =
            filter_from(c.choice("resize_filter", &["nearest", "bilinear"], "bilinear")?);
        let emit_region = c.bool("emit_region", true)?;
        c.finish()?;
        Ok(HstfConfig {
            map: MapConfig {
                meters_per_pixel: mpp,
                size_px,
                origin,
                filter: paste,
            },
            pose_size,
            tile_size,
            grids,
            feature_cells_per_tile,
            global_view,
            resize_filter,
            emit_region,
        })
    }
}

/// The hstf plugin: one global map per episode.
pub struct Hstf {
    cfg: HstfConfig,
    map: GlobalMap,
    /// What the last successful step rendered, and into which buffers.
    rendered: Option<Rendered>,
    partial_renders: u64,
}

/// Everything the rendered tiles and global view depend on besides the canvas pixels.
#[derive(Debug, Clone, Copy, PartialEq)]
struct RenderKey {
    region: PixelRect,
    grid: Grid,
    mosaic: Fit,
    global: Fit,
}

/// A step's rendering: its key, the call of `Outputs` it wrote, and the (address, length) of the
/// buffers it wrote. The SDK keeps an output's buffer from one call to the next
/// (`Outputs::alloc_for_overwrite`), so when the next step has the same key and gets the same
/// buffers back, only the pixels that read a changed canvas pixel need rendering again: while
/// the drone flies inside the explored rectangle, that is the new view's footprint, not the
/// whole mosaic.
#[derive(Debug, Clone, Copy)]
struct Rendered {
    key: RenderKey,
    call: CallId,
    tiles: (usize, usize),
    global: (usize, usize),
}

fn buffer_id(b: &[u8]) -> (usize, usize) {
    (b.as_ptr() as usize, b.len())
}

impl Hstf {
    pub fn new(cfg: HstfConfig) -> Hstf {
        Hstf {
            map: GlobalMap::new(cfg.map.clone()),
            cfg,
            rendered: None,
            partial_renders: 0,
        }
    }

    pub fn map(&self) -> &GlobalMap {
        &self.map
    }

    /// The view side in metres for a pose's third component.
    pub fn view_side(&self, third: f64) -> f64 {
        match self.cfg.pose_size {
            PoseSize::Side => third,
            PoseSize::Altitude {
                side_per_altitude,
                ground_z,
            } => side_per_altitude * (third - ground_z),
        }
    }

    /// How many steps rendered their tiles only where the canvas changed.
    pub fn partial_renders(&self) -> u64 {
        self.partial_renders
    }

    /// Starts a new episode.
    pub fn reset(&mut self) {
        self.map.reset();
        self.rendered = None;
    }

    /// One step: paste, then write every output. Tiles and global view are rendered again only
    /// where they read canvas pixels that changed, when `out` is the one the last step wrote and
    /// the region, grid and fits are the same (the values are those of a full rendering).
    pub fn step(
        &mut self,
        view: &RgbImage<'_>,
        pose: [f64; 4],
        out: &mut Outputs,
    ) -> Result<(), PluginError> {
        // Taken first: whatever fails below, the next step renders in full.
        let previous = self.rendered.take();
        let side = self.view_side(pose[2]);
        if let PoseSize::Altitude {
            side_per_altitude,
            ground_z,
        } = self.cfg.pose_size
        {
            if side <= 0.0 || side.is_nan() {
                return Err(PluginError::input(
                    "pose",
                    format!(
                        "altitude {} m gives a view side of {side} m ({side_per_altitude} · (z − {ground_z})); it must be > 0",
                        pose[2]
                    ),
                ));
            }
        }
        let stats = self
            .map
            .paste(
                view,
                ViewPose {
                    x: pose[0],
                    y: pose[1],
                    side_m: side,
                    heading_deg: pose[3],
                },
            )
            .map_err(|e| match e {
                map::PasteError::View(m) => PluginError::input("view", m),
                map::PasteError::Pose(m) => PluginError::input("pose", m),
            })?;
        let changed = self.map.take_changed();
        let (Some(region), Some(raster), Some(region_from_world), Some(bounds)) = (
            self.map.region(),
            self.map.region_raster(),
            self.map.region_from_world(),
            self.map.region_bounds(),
        ) else {
            return Err(PluginError::input(
                "pose",
                format!(
                    "the view covers no canvas pixel (side {side} m at {} m/px, {} pixels clipped)",
                    self.cfg.map.meters_per_pixel, stats.clipped
                ),
            ));
        };
        let (w, h) = (region.cols, region.rows);
        let t = self.cfg.tile_size;
        let filter = self.cfg.resize_filter;

        let grid = select_grid(w, h, t, &self.cfg.grids);
        let mosaic = Fit::resize_and_pad(w, h, grid.cols * t, grid.rows * t);
        let global = match self.cfg.global_view {
            GlobalView::Pad => Fit::resize_and_pad(w, h, t, t),
            GlobalView::Stretch => Fit::stretch(w, h, t, t),
        };
        let key = RenderKey {
            region,
            grid,
            mosaic,
            global,
        };
        // Region-relative rows and columns of the canvas pixels pasted since the last step.
        let changed = changed.map(|c| {
            (
                c.row0 - region.row0..c.row0 - region.row0 + c.rows,
                c.col0 - region.col0..c.col0 - region.col0 + c.cols,
            )
        });
        let previous = previous.filter(|p| p.key == key && p.call.next() == out.call());
        // Renders `window` of `fit` into `buf`: only the changed part when `buf` holds the last
        // step's rendering of it (`kept`), all of it otherwise.
        let render = |fit: &Fit, window: Window, buf: &mut [u8], kept: bool| {
            if !kept {
                fit.render_window(
                    &raster,
                    filter,
                    window.row0,
                    window.col0,
                    window.rows,
                    window.cols,
                    buf,
                );
                return;
            }
            if let Some((rows, cols)) = &changed {
                let (rows, cols) = fit.touched(filter, window, rows.clone(), cols.clone());
                fit.render_part(&raster, filter, window, rows, cols, buf);
            }
        };

        let n_tiles = grid.rows * grid.cols;
        // `render_window` writes every byte of a window (the padding as zeros).
        let tiles = out.alloc_for_overwrite::<u8>("tiles", &[n_tiles, t, t, 3])?;
        let tiles_id = buffer_id(tiles);
        let kept = previous.is_some_and(|p| p.tiles == tiles_id);
        self.partial_renders += kept as u64;
        for (k, tile) in tiles.chunks_exact_mut(t * t * 3).enumerate() {
            let (i, j) = (k / grid.cols, k % grid.cols);
            let window = Window {
                row0: i * t,
                col0: j * t,
                rows: t,
                cols: t,
            };
            render(&mosaic, window, tile, kept);
        }
        out.put::<i64>("tile_grid", &[2], &[grid.rows as i64, grid.cols as i64])?;

        let gv = out.alloc_for_overwrite::<u8>("global_view", &[t, t, 3])?;
        let global_id = buffer_id(gv);
        let kept = previous.is_some_and(|p| p.global == global_id);
        let window = Window {
            row0: 0,
            col0: 0,
            rows: t,
            cols: t,
        };
        render(&global, window, gv, kept);

        if self.cfg.emit_region {
            raster.copy_to(out.alloc::<u8>("region", &[h, w, 3])?);
            self.map
                .copy_region_mask(out.alloc::<u8>("region_mask", &[h, w])?);
        }

        let through = |fit: &Fit| -> Affine {
            region_from_world.then_scale_offset(
                fit.scale_u(),
                fit.scale_v(),
                fit.off_u as f64,
                fit.off_v as f64,
            )
        };
        let mosaic_from_world = through(&mosaic);
        let cell = self.cfg.feature_cells_per_tile as f64 / t as f64;
        let grid_from_world = mosaic_from_world.then_scale_offset(cell, cell, 0.0, 0.0);
        for (name, a) in [
            ("region_from_world", region_from_world),
            ("mosaic_from_world", mosaic_from_world),
            ("grid_from_world", grid_from_world),
            ("global_from_world", through(&global)),
        ] {
            out.put::<f64>(name, &[2, 3], &a.to_row_major())?;
        }
        out.put::<f64>("region_bounds", &[4], &bounds)?;
        out.scalar::<i64>("painted_pixels", stats.painted as i64)?;
        out.scalar::<i64>("clipped_pixels", stats.clipped as i64)?;
        out.scalar::<i64>("explored_pixels", self.map.explored_pixels() as i64)?;
        self.rendered = Some(Rendered {
            key,
            call: out.call(),
            tiles: tiles_id,
            global: global_id,
        });
        Ok(())
    }
}

impl Plugin for Hstf {
    const KIND: PluginKind = PluginKind::MapBuilder;
    const ID: &'static str = "aeronav.hstf";
    const VERSION: &'static str = env!("CARGO_PKG_VERSION");

    fn create(config: &serde_json::Value) -> Result<Self, PluginError> {
        Ok(Hstf::new(HstfConfig::from_json(config)?))
    }

    fn reset(&mut self) {
        Hstf::reset(self);
    }

    fn process(&mut self, inputs: &Inputs<'_>, out: &mut Outputs) -> Result<(), PluginError> {
        inputs.reject_unknown(&["view", "pose"])?;
        let view = inputs.tensor::<u8>("view", &[Dim::Any, Dim::Any, Dim::Exact(3)])?;
        let (h, w) = (view.shape.dims()[0], view.shape.dims()[1]);
        if w == 0 || h == 0 {
            return Err(PluginError::input(
                "view",
                format!("empty image {}", view.shape),
            ));
        }
        let pose = inputs.vector::<f64>("pose", 4)?;
        aeronav_plugin_sdk::require_finite("pose", pose)?;
        let pose = [pose[0], pose[1], pose[2], pose[3]];
        self.step(&RgbImage::new(w, h, view.data), pose, out)
    }
}

export_plugin!(Hstf);
