//! aeronav sta plugin (cdylib loaded at run time through the plugin ABI): the non-neural half of
//! AerialVLA's Spatio-Temporal Attention.
//!
//! It keeps, per episode, each past step's view features average-pooled to N_τ tokens
//! (v^τ = flatten(avgpool2d(v))) and its waypoint. Given the feature grid of the current global map
//! (v^g_t, from the AnyRes tiles of hstf's R_t) and hstf's world → grid transform, it projects each
//! past waypoint onto the grid (p̂) and gathers the cells within Euclidean distance d_j of p̂ for
//! each radius (default 1, 2, 3 cells), padded to a fixed size with a mask; plus the temporal
//! indices for the temporal embedding ε. The cells of every radius are gathered once per step in
//! one fixed, distance-ordered layout — radius d_j's crop η_{d_j} is the first N_j slots, selected
//! by its own mask row — instead of once per radius, which writes a third of the memory with the
//! same information. The outputs are the inputs of the STA cross-attention graph: query = step
//! tokens, keys/values = crop tokens under the radius's mask.
//!
//! The math lives in [`crop`]; [`Sta`] adapts it. Tensor contracts: `plugins/README.md`.

pub mod crop;

use aeronav_plugin_sdk::{
    export_plugin, require_finite, Config, Dim, Inputs, Outputs, Plugin, PluginError, PluginKind,
};
use crop::{
    adaptive_avg_pool, disc_offsets, gather_crop, prefix_within, project_cell, FeatureGrid,
};
use std::collections::VecDeque;

/// What happens when the history is full and a new step arrives.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Overflow {
    /// Drop the oldest step.
    Sliding,
    /// Empty the history, then add the new step.
    Reset,
}

#[derive(Debug, Clone, PartialEq)]
pub struct StaConfig {
    pub radii: Vec<f64>,
    pub pool_rows: usize,
    pub pool_cols: usize,
    pub max_history: usize,
    pub overflow: Overflow,
    pub include_current: bool,
}

impl StaConfig {
    pub fn from_json(value: &serde_json::Value) -> Result<StaConfig, PluginError> {
        let c = Config::new(value)?;
        let radii = c
            .opt_f64_array("radii")?
            .unwrap_or_else(|| vec![1.0, 2.0, 3.0]);
        if radii.is_empty() || radii.len() > 8 {
            return Err(c.error(
                "radii",
                format!("expected 1 to 8 radii, found {}", radii.len()),
            ));
        }
        if let Some((i, r)) = radii
            .iter()
            .enumerate()
            .find(|(_, r)| !(**r >= 0.0 && **r <= 16.0))
        {
            return Err(PluginError::config(
                format!("radii[{i}]"),
                format!("must be within 0..=16 cells, found {r}"),
            ));
        }
        let pool = c
            .opt_f64_array("pool_grid")?
            .unwrap_or_else(|| vec![2.0, 2.0]);
        let valid_pool = pool.len() == 2
            && pool
                .iter()
                .all(|v| v.fract() == 0.0 && (1.0..=64.0).contains(v));
        if !valid_pool {
            return Err(c.error(
                "pool_grid",
                format!("expected [rows, cols], integers in 1..=64, found {pool:?}"),
            ));
        }
        let max_history = c.usize_in("max_history", 32, 1, 4096)?;
        let overflow = match c.choice("history_overflow", &["sliding", "reset"], "sliding")? {
            "sliding" => Overflow::Sliding,
            _ => Overflow::Reset,
        };
        let include_current = c.bool("include_current", false)?;
        c.finish()?;
        Ok(StaConfig {
            radii,
            pool_rows: pool[0] as usize,
            pool_cols: pool[1] as usize,
            max_history,
            overflow,
            include_current,
        })
    }

    /// N_τ.
    pub fn tokens_per_step(&self) -> usize {
        self.pool_rows * self.pool_cols
    }
}

struct Step {
    index: i64,
    x: f64,
    y: f64,
    tokens: Vec<f32>,
}

/// The sta plugin: the pooled history of one episode.
pub struct Sta {
    cfg: StaConfig,
    /// The offsets of the largest radius, distance-ordered.
    offsets: Vec<(i64, i64)>,
    /// N_j: how many leading slots each radius uses.
    radius_slots: Vec<usize>,
    history: VecDeque<Step>,
    next_index: i64,
    view_dim: Option<usize>,
    // Reused between steps so that a step allocates nothing once warm.
    scratch_centers: Vec<(i64, i64)>,
    scratch_valid: Vec<f32>,
    scratch_cells: Vec<i64>,
}

impl Sta {
    pub fn new(cfg: StaConfig) -> Sta {
        let largest = cfg.radii.iter().copied().fold(0.0, f64::max);
        let offsets = disc_offsets(largest);
        let radius_slots = cfg
            .radii
            .iter()
            .map(|&r| prefix_within(&offsets, r))
            .collect();
        Sta {
            cfg,
            offsets,
            radius_slots,
            history: VecDeque::new(),
            next_index: 0,
            view_dim: None,
            scratch_centers: Vec::new(),
            scratch_valid: Vec::new(),
            scratch_cells: Vec::new(),
        }
    }

    /// N: the padded crop size (the number of cells of the largest radius).
    pub fn crop_slots(&self) -> usize {
        self.offsets.len()
    }

    /// N_j for each configured radius, in configuration order.
    pub fn radius_slots(&self) -> &[usize] {
        &self.radius_slots
    }

    pub fn history_len(&self) -> usize {
        self.history.len()
    }

    /// Pools a step's view features and appends it to the history (applying the overflow rule).
    pub fn push(&mut self, view: &FeatureGrid<'_>, x: f64, y: f64) -> Result<(), PluginError> {
        if let Some(d) = self.view_dim {
            if d != view.dim {
                return Err(PluginError::input(
                    "view_features",
                    format!("feature dimension {} differs from the {d} of earlier steps in this episode", view.dim),
                ));
            }
        }
        let n = self.cfg.tokens_per_step() * view.dim;
        let mut tokens = match self.history.len() == self.cfg.max_history {
            true => match self.cfg.overflow {
                Overflow::Sliding => self
                    .history
                    .pop_front()
                    .map(|s| s.tokens)
                    .unwrap_or_default(),
                Overflow::Reset => {
                    let reused = self
                        .history
                        .pop_front()
                        .map(|s| s.tokens)
                        .unwrap_or_default();
                    self.history.clear();
                    reused
                }
            },
            false => Vec::new(),
        };
        tokens.resize(n, 0.0);
        adaptive_avg_pool(
            view.data,
            view.rows,
            view.cols,
            view.dim,
            self.cfg.pool_rows,
            self.cfg.pool_cols,
            &mut tokens,
        );
        self.history.push_back(Step {
            index: self.next_index,
            x,
            y,
            tokens,
        });
        self.next_index += 1;
        self.view_dim = Some(view.dim);
        Ok(())
    }

    /// Writes the outputs for the steps in the history.
    pub fn write_outputs(
        &mut self,
        map: &FeatureGrid<'_>,
        grid_from_world: &[f64; 6],
        out: &mut Outputs,
    ) -> Result<(), PluginError> {
        let t = self.history.len();
        let nt = self.cfg.tokens_per_step();
        let dv = self.view_dim.unwrap_or(0);
        // Written in full below (every step's tokens, or nothing when dv = 0).
        let step_tokens = out.alloc_for_overwrite::<f32>("step_tokens", &[t, nt, dv])?;
        if dv > 0 {
            for (dst, s) in step_tokens.chunks_exact_mut(nt * dv).zip(&self.history) {
                dst.copy_from_slice(&s.tokens);
            }
        }
        let j = self.radius_slots.len();
        let (n, d) = (self.offsets.len(), map.dim);
        self.scratch_centers.clear();
        self.scratch_centers.extend(
            self.history
                .iter()
                .map(|s| project_cell(grid_from_world, s.x, s.y)),
        );
        self.scratch_valid.resize(t * n, 0.0);
        self.scratch_cells.resize(t * n * 2, 0);
        // `gather_crop` writes every slot of every step.
        let tokens = out.alloc_for_overwrite::<f32>("crop_tokens", &[t, n, d])?;
        for (ti, &center) in self.scratch_centers.iter().enumerate() {
            gather_crop(
                map,
                center,
                &self.offsets,
                &mut tokens[ti * n * d..(ti + 1) * n * d],
                &mut self.scratch_valid[ti * n..(ti + 1) * n],
                &mut self.scratch_cells[ti * n * 2..(ti + 1) * n * 2],
            );
        }
        let mask = out.alloc::<f32>("crop_mask", &[t, j, n])?;
        for (ti, valid) in self
            .scratch_valid
            .chunks_exact(n.max(1))
            .take(t)
            .enumerate()
        {
            for (ji, &nj) in self.radius_slots.iter().enumerate() {
                let row = &mut mask[(ti * j + ji) * n..(ti * j + ji + 1) * n];
                row[..nj].copy_from_slice(&valid[..nj]);
            }
        }
        out.put::<i64>("crop_cells", &[t, n, 2], &self.scratch_cells)?;
        let offsets = out.alloc::<i64>("crop_offsets", &[n, 2])?;
        for (dst, &(dr, dc)) in offsets.chunks_exact_mut(2).zip(&self.offsets) {
            dst.copy_from_slice(&[dr, dc]);
        }
        let wc = out.alloc::<i64>("waypoint_cells", &[t, 2])?;
        for (dst, &(r, c)) in wc.chunks_exact_mut(2).zip(&self.scratch_centers) {
            dst.copy_from_slice(&[r, c]);
        }
        let ti = out.alloc::<i64>("temporal_index", &[t])?;
        for (dst, s) in ti.iter_mut().zip(&self.history) {
            *dst = s.index;
        }
        Ok(())
    }
}

fn grid<'a>(t: &aeronav_plugin_sdk::Tensor<'a, f32>) -> FeatureGrid<'a> {
    let d = t.shape.dims();
    FeatureGrid {
        data: t.data,
        rows: d[0],
        cols: d[1],
        dim: d[2],
    }
}

impl Plugin for Sta {
    const KIND: PluginKind = PluginKind::HistoryCropper;
    const ID: &'static str = "aeronav.sta";
    const VERSION: &'static str = env!("CARGO_PKG_VERSION");

    fn create(config: &serde_json::Value) -> Result<Self, PluginError> {
        Ok(Sta::new(StaConfig::from_json(config)?))
    }

    fn reset(&mut self) {
        self.history.clear();
        self.next_index = 0;
        self.view_dim = None;
    }

    fn process(&mut self, inputs: &Inputs<'_>, out: &mut Outputs) -> Result<(), PluginError> {
        inputs.reject_unknown(&[
            "map_features",
            "grid_from_world",
            "view_features",
            "position",
        ])?;
        let hwd = [Dim::Any, Dim::Any, Dim::Any];
        let map = inputs.tensor::<f32>("map_features", &hwd)?;
        let transform = inputs.tensor::<f64>("grid_from_world", &[Dim::Exact(2), Dim::Exact(3)])?;
        let transform: [f64; 6] = transform.require_finite()?.try_into().expect("2×3");
        let view = inputs.optional_tensor::<f32>("view_features", &hwd)?;
        let position = inputs.optional_vector::<f64>("position", 2)?;
        let new_step =
            match (view, position) {
                (Some(v), Some(p)) => {
                    require_finite("position", p)?;
                    let g = grid(&v);
                    if g.rows == 0 || g.cols == 0 || g.dim == 0 {
                        return Err(PluginError::input(
                            "view_features",
                            format!("empty grid {}", v.shape),
                        ));
                    }
                    Some((g, p[0], p[1]))
                }
                (None, None) => None,
                (Some(_), None) => {
                    return Err(PluginError::input(
                        "position",
                        "missing: view_features was given, position (f64 [2]) must come with it",
                    ))
                }
                (None, Some(_)) => return Err(PluginError::input(
                    "view_features",
                    "missing: position was given, view_features (f32 [h, w, D]) must come with it",
                )),
            };
        let map = grid(&map);
        if self.cfg.include_current {
            if let Some((g, x, y)) = new_step {
                self.push(&g, x, y)?;
            }
            self.write_outputs(&map, &transform, out)
        } else {
            self.write_outputs(&map, &transform, out)?;
            if let Some((g, x, y)) = new_step {
                self.push(&g, x, y)?;
            }
            Ok(())
        }
    }
}

export_plugin!(Sta);
