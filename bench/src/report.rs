//! The benchmark's report: its JSON form (serde) and the markdown tables printed by `aeronav bench`.

use std::fmt::Write;
use std::path::PathBuf;

use aeronav_core::navigator::PipelineKind;
use serde::{Deserialize, Serialize};

use crate::child::ColdSample;
use crate::graphs::{GenerationResult, VisionTiming};
use crate::hardware::{Bandwidth, Machine};
use crate::python::Parity;
use crate::stats::{ratio, StageKind, StepSummary};

pub const REPORT_SCHEMA: u32 = 1;

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Report {
    pub schema: u32,
    pub aeronav_version: String,
    pub quick: bool,
    pub bundle: PathBuf,
    pub machine: Machine,
    /// `/proc/loadavg` when the run ended (the start is in `machine`).
    pub load_average_end: Option<[f64; 3]>,
    pub intra_op_threads: usize,
    pub python: Option<serde_json::Value>,
    pub pipelines: Vec<PipelineResult>,
    pub history: Option<HistorySeries>,
    pub generation: Vec<GenerationResult>,
    /// The 4-bit decoder variant closest to its bandwidth bound (the target's), from
    /// `decoder_bounds`.
    pub decoder_bound: Option<DecoderBound>,
    /// Every 4-bit decoder variant of the bundle against its bound (absent from runs before
    /// session 14, which measured `q4` only).
    #[serde(default)]
    pub decoder_bounds: Vec<DecoderBound>,
    pub vision: Option<VisionResult>,
    pub cold_start: Option<ColdStartResult>,
    pub bandwidth: Bandwidth,
    pub targets: Vec<Target>,
    pub wall_s: f64,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct PipelineResult {
    pub pipeline: PipelineKind,
    pub episode: String,
    /// World steps per episode and timed episodes.
    pub world_steps: usize,
    pub reps: usize,
    /// Moves the host refused (map edge, canvas, ground): the drone stayed in place.
    pub rejected_moves: usize,
    /// Over every decision that ran the model, every repetition.
    pub aeronav: StepSummary,
    pub python: Option<StepSummary>,
    /// aeronav's median step / the reference's, over the same steps.
    pub step_ratio: Option<f64>,
    pub parity: Option<Parity>,
    pub dump: PathBuf,
}

impl PipelineResult {
    /// The step ratio that aeronav's graph time alone gives: its median step without the plugin
    /// and glue share, over the reference's median step. The reference runs the same graphs with
    /// the same session options, so no change to aeronav's own code can bring the ratio below this.
    pub fn graph_floor(&self) -> Option<f64> {
        let py = self.python.as_ref()?;
        (py.median_total_ms > 0.0).then(|| {
            (1.0 - self.aeronav.plugins_and_glue_share) * self.aeronav.median_total_ms
                / py.median_total_ms
        })
    }
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct HistorySeries {
    pub pipeline: PipelineKind,
    /// The reported history lengths (t = the step's 1-based index: the map and crops hold t views).
    pub t: Vec<usize>,
    pub aeronav_ms: Vec<Option<f64>>,
    pub python_ms: Vec<Option<f64>>,
    /// Median over repetitions of every step, t = 1, 2, ….
    pub aeronav_series: Vec<f64>,
    pub python_series: Vec<f64>,
    /// latency(t_max) / latency(t = 1) for aeronav.
    pub ratio_last_first: Option<f64>,
    pub python_ratio_last_first: Option<f64>,
    pub chart: PathBuf,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct DecoderBound {
    pub variant: String,
    pub weight_bytes: u64,
    pub bandwidth_gb_per_s: f64,
    /// Tokens per second if every weight byte were read once per token at that bandwidth.
    pub bound_tokens_per_s: f64,
    pub measured_tokens_per_s: f64,
    /// bound / measured (≤ 2 is the target).
    pub ratio: f64,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct VisionGraphResult {
    pub role: String,
    pub variant: Option<String>,
    pub file: String,
    pub gflop_per_image: f64,
    pub timings: Vec<VisionTiming>,
    pub best_gflops: f64,
    pub fraction_of_peak: f64,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct VisionResult {
    pub peak_ort_gflops: f64,
    pub peak_numpy_gflops: f64,
    /// The larger of the two: the peak the graphs are compared with.
    pub peak_gflops: f64,
    pub peak_what: String,
    pub graphs: Vec<VisionGraphResult>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ColdSummary {
    pub first_decision_ms: f64,
    pub open_ms: Option<f64>,
    pub peak_rss_mib: Option<f64>,
    pub samples: Vec<ColdSample>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ColdStartResult {
    pub steps_replayed: usize,
    /// With the graph cache warm (aeronav's default): the graphs as ONNX Runtime optimised them
    /// in an earlier process.
    pub aeronav: ColdSummary,
    /// The same children with `AERONAV_GRAPH_CACHE=off`: every graph optimised at opening, as
    /// the Python reference does.
    #[serde(default)]
    pub aeronav_no_graph_cache: Option<ColdSummary>,
    pub python: Option<ColdSummary>,
    /// The reference with `--map-images-per-call 1`: the AerialVLA map's images encoded one per
    /// vision call, as aeronav does by default (the reference's own way is one batch).
    #[serde(default)]
    pub python_map_one_image_per_call: Option<ColdSummary>,
    pub cold_start_ratio: Option<f64>,
    pub peak_rss_ratio: Option<f64>,
    /// sha256 of the files the AerialVLA navigator loads, asking off (what `Bundle::load` does
    /// first), page cache warm.
    pub aeronav_bundle_verify_ms: f64,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Target {
    pub name: String,
    pub value: Option<f64>,
    pub target: String,
    pub met: Option<bool>,
}

fn opt(v: Option<f64>, digits: usize) -> String {
    v.map_or("–".into(), |v| format!("{v:.digits$}"))
}

impl Report {
    /// The report as markdown: machine, per-stage tables, history series, generation, memory,
    /// efficiency and the targets.
    pub fn markdown(&self) -> String {
        let mut s = String::new();
        let m = &self.machine;
        let load = |l: Option<[f64; 3]>| {
            l.map_or("?".into(), |l| {
                format!("{:.2} / {:.2} / {:.2}", l[0], l[1], l[2])
            })
        };
        let _ = writeln!(
            s,
            "Machine: {} ({} CPUs), ONNX Runtime intra-op threads {}; load average (1/5/15 min) {} at the start, {} at the end; {} run, {:.0} s.",
            m.cpu_model,
            m.cpus,
            self.intra_op_threads,
            load(m.load_average),
            load(self.load_average_end),
            if self.quick { "quick" } else { "full" },
            self.wall_s
        );
        if let Some(py) = &self.python {
            let _ = writeln!(s, "Python reference: {py}.");
        }
        for p in &self.pipelines {
            let _ = writeln!(
                s,
                "\n### {} step latency (ms): {} × {} world steps of {}, every decision that ran the model ({} samples)\n",
                p.pipeline, p.reps, p.world_steps, p.episode, p.aeronav.samples
            );
            let _ = writeln!(
                s,
                "| stage | kind | aeronav median | aeronav mean | Python median | Python mean |"
            );
            let _ = writeln!(s, "|---|---|---:|---:|---:|---:|");
            for st in &p.aeronav.stages {
                let py = p
                    .python
                    .as_ref()
                    .and_then(|py| py.stages.iter().find(|x| x.name == st.name));
                let kind = match st.kind {
                    StageKind::Graph => "graph",
                    StageKind::Plugin => "plugin",
                    StageKind::Glue => "glue",
                };
                let _ = writeln!(
                    s,
                    "| {} | {kind} | {:.2} | {:.2} | {} | {} |",
                    st.name,
                    st.median_ms,
                    st.mean_ms,
                    opt(py.map(|x| x.median_ms), 2),
                    opt(py.map(|x| x.mean_ms), 2)
                );
            }
            let _ = writeln!(
                s,
                "| **step** | | **{:.1}** | {:.1} | {} | {} |",
                p.aeronav.median_total_ms,
                p.aeronav.mean_total_ms,
                opt(p.python.as_ref().map(|x| x.median_total_ms), 1),
                opt(p.python.as_ref().map(|x| x.mean_total_ms), 1)
            );
            let _ = writeln!(
                s,
                "\nPlugins + glue: {:.2} % of the step (Python reference {}). aeronav / Python step: {}. Host-refused moves: {}.",
                100.0 * p.aeronav.plugins_and_glue_share,
                p.python
                    .as_ref()
                    .map_or("–".into(), |x| format!("{:.2} %", 100.0 * x.plugins_and_glue_share)),
                opt(p.step_ratio, 2),
                p.rejected_moves
            );
            if let (Some(py), Some(floor)) = (&p.python, p.graph_floor()) {
                let _ = writeln!(
                    s,
                    "The graphs are {:.1} % of aeronav's step: with plugins and glue at no cost, aeronav / Python would still be {floor:.2} (aeronav's graph time over the Python step, {:.1} / {:.1} ms).",
                    100.0 * (1.0 - p.aeronav.plugins_and_glue_share),
                    floor * py.median_total_ms,
                    py.median_total_ms
                );
            }
            if let Some(par) = &p.parity {
                let _ = writeln!(
                    s,
                    "Decision parity (Python reference vs aeronav): {} decisions, {} mismatches, largest MOVE target difference {:.1e} m.",
                    par.checked,
                    par.mismatches.len(),
                    par.max_target_diff_m
                );
            }
        }
        if let Some(h) = &self.history {
            let _ = writeln!(
                s,
                "\n### {} step latency against history length t (median over repetitions, ms)\n",
                h.pipeline
            );
            let _ = writeln!(s, "| t | aeronav | Python |");
            let _ = writeln!(s, "|---:|---:|---:|");
            for (i, t) in h.t.iter().enumerate() {
                let _ = writeln!(
                    s,
                    "| {t} | {} | {} |",
                    opt(h.aeronav_ms[i], 1),
                    opt(h.python_ms[i], 1)
                );
            }
            let _ = writeln!(
                s,
                "\nlatency(t = {}) / latency(t = 1): aeronav {}, Python {}. Chart: {}.",
                h.t.last().unwrap_or(&0),
                opt(h.ratio_last_first, 2),
                opt(h.python_ratio_last_first, 2),
                h.chart.display()
            );
        }
        if !self.generation.is_empty() {
            let _ = writeln!(s, "\n### Question generation (greedy)\n");
            let _ = writeln!(
                s,
                "| decoder | weights (MB) | prompt tokens | prefill (ms) | generated tokens | decode (tokens/s) |"
            );
            let _ = writeln!(s, "|---|---:|---:|---:|---:|---:|");
            for g in &self.generation {
                let _ = writeln!(
                    s,
                    "| {} | {:.0} | {} | {:.1} | {} | {:.1} |",
                    g.variant,
                    g.weight_bytes as f64 / 1e6,
                    g.prompt_tokens,
                    g.prefill_ms,
                    g.generated_tokens,
                    g.decode_tokens_per_s
                );
            }
            if self
                .generation
                .iter()
                .any(|g| g.follow_up_prompt_tokens > 0)
            {
                let _ = writeln!(
                    s,
                    "\nThe second question of an episode (the first question and its answer added to the dialogue):\n"
                );
                let _ = writeln!(
                    s,
                    "| decoder | prompt tokens | prefill from scratch (ms) | prefill reusing the first prompt's cache (ms) | tokens reused |"
                );
                let _ = writeln!(s, "|---|---:|---:|---:|---:|");
                for g in &self.generation {
                    let _ = writeln!(
                        s,
                        "| {} | {} | {:.1} | {:.1} | {} |",
                        g.variant,
                        g.follow_up_prompt_tokens,
                        g.follow_up_prefill_ms,
                        g.follow_up_reused_prefill_ms,
                        g.follow_up_reused_tokens
                    );
                }
            }
        }
        let bounds = match (&self.decoder_bounds[..], &self.decoder_bound) {
            ([], Some(b)) => std::slice::from_ref(b),
            (all, _) => all,
        };
        for b in bounds {
            let _ = writeln!(
                s,
                "\n{} decoder: {:.0} MB of weights at {:.1} GB/s ({}) bound decoding at {:.1} tokens/s; measured {:.1} tokens/s, {:.2}× below the bound.",
                b.variant,
                b.weight_bytes as f64 / 1e6,
                b.bandwidth_gb_per_s,
                self.bandwidth.what,
                b.bound_tokens_per_s,
                b.measured_tokens_per_s,
                b.ratio
            );
        }
        if let Some(v) = &self.vision {
            let _ = writeln!(
                s,
                "\n### Vision graphs against the fp32 peak\n\nPeak: {:.1} GFLOP/s ({}: ONNX Runtime {:.1}, numpy {:.1}).\n",
                v.peak_gflops, v.peak_what, v.peak_ort_gflops, v.peak_numpy_gflops
            );
            let _ = writeln!(
                s,
                "| graph | GFLOP / image | batch | median ms | GFLOP/s | of peak |"
            );
            let _ = writeln!(s, "|---|---:|---:|---:|---:|---:|");
            for g in &v.graphs {
                let name = match &g.variant {
                    Some(var) => format!("{} ({var})", g.role),
                    None => g.role.clone(),
                };
                for t in &g.timings {
                    let rate = g.gflop_per_image * t.batch as f64 / (t.median_ms / 1e3);
                    let _ = writeln!(
                        s,
                        "| {name} | {:.3} | {} | {:.1} | {:.1} | {:.1} % |",
                        g.gflop_per_image,
                        t.batch,
                        t.median_ms,
                        rate,
                        100.0 * rate / v.peak_gflops
                    );
                }
            }
        }
        if let Some(c) = &self.cold_start {
            let _ = writeln!(
                s,
                "\n### Cold start and memory (child processes replaying {} steps of the AerialVLA episode)\n",
                c.steps_replayed
            );
            let _ = writeln!(s, "| | process start → first decision (ms) | of which opening (ms) | peak RSS (MiB) |");
            let _ = writeln!(s, "|---|---:|---:|---:|");
            let row = |name: &str, x: &ColdSummary| {
                format!(
                    "| {name} | {:.0} | {} | {} |",
                    x.first_decision_ms,
                    opt(x.open_ms, 0),
                    opt(x.peak_rss_mib, 0)
                )
            };
            let _ = writeln!(s, "{}", row("aeronav", &c.aeronav));
            if let Some(n) = &c.aeronav_no_graph_cache {
                let _ = writeln!(s, "{}", row("aeronav, graph cache off", n));
            }
            if let Some(p) = &c.python {
                let _ = writeln!(s, "{}", row("Python reference", p));
            }
            if let Some(p) = &c.python_map_one_image_per_call {
                let _ = writeln!(
                    s,
                    "{}",
                    row("Python reference, map images one per vision call", p)
                );
            }
            let _ = writeln!(
                s,
                "\nRatios aeronav / Python: cold start {}, peak RSS {}. aeronav opens the graphs as ONNX Runtime optimised them for this machine in an earlier process (its graph cache, warm here; the Python reference optimises them at every start, as aeronav does with the cache off). aeronav verifies the sha256 of the files it loads (each before ONNX Runtime reads it): {:.0} ms of hashing (page cache warm), on a helper thread beside the opening.",
                opt(c.cold_start_ratio, 2),
                opt(c.peak_rss_ratio, 2),
                c.aeronav_bundle_verify_ms
            );
            if let (Some(n), Some(p)) = (&c.aeronav_no_graph_cache, &c.python) {
                let _ = writeln!(
                    s,
                    "With the graph cache off, aeronav / Python: cold start {}, peak RSS {}.",
                    opt(
                        ratio(Some(n.first_decision_ms), Some(p.first_decision_ms)),
                        2
                    ),
                    opt(ratio(n.peak_rss_mib, p.peak_rss_mib), 2)
                );
            }
            if let Some(p) = &c.python_map_one_image_per_call {
                let _ = writeln!(
                    s,
                    "aeronav encodes the AerialVLA map's images (global view and tiles) one per vision call (`pipelines.aerialvla.map_images_per_call`, default 1), the reference as one batch; against the reference doing the same, aeronav / Python: cold start {}, peak RSS {}.",
                    opt(
                        ratio(Some(c.aeronav.first_decision_ms), Some(p.first_decision_ms)),
                        2
                    ),
                    opt(ratio(c.aeronav.peak_rss_mib, p.peak_rss_mib), 2)
                );
            }
        }
        let _ = writeln!(s, "\n### The issue's targets\n");
        let _ = writeln!(s, "| target | measured | goal | met |");
        let _ = writeln!(s, "|---|---:|---|---|");
        for t in &self.targets {
            let _ = writeln!(
                s,
                "| {} | {} | {} | {} |",
                t.name,
                opt(t.value, 3),
                t.target,
                match t.met {
                    Some(true) => "yes",
                    Some(false) => "no",
                    None => "not measured",
                }
            );
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::stats::StepTiming;

    fn steps(graph_ms: f64, plugin_ms: f64) -> StepSummary {
        let one = |step| StepTiming {
            step,
            stages: vec![("vision".into(), graph_ms), ("hstf".into(), plugin_ms)],
            total_ms: graph_ms + plugin_ms,
        };
        StepSummary::of(&[one(0), one(1), one(2)]).expect("samples")
    }

    #[test]
    fn graph_floor_is_aeronavs_graph_time_over_the_python_step() {
        let mut p = PipelineResult {
            pipeline: PipelineKind::CityNav,
            episode: "e".into(),
            world_steps: 3,
            reps: 1,
            rejected_moves: 0,
            aeronav: steps(18.0, 2.0),
            python: None,
            step_ratio: None,
            parity: None,
            dump: PathBuf::new(),
        };
        assert_eq!(p.graph_floor(), None, "no reference, no floor");
        p.python = Some(steps(19.0, 5.0));
        let floor = p.graph_floor().expect("floor");
        assert!((floor - 18.0 / 24.0).abs() < 1e-12, "{floor}");
    }
}
