//! Several `aeronav bench` reports side by side: one markdown table with a column per run and the
//! median over the runs, the targets judged on those medians, and the section of a README
//! between two markers replaced by that text (`aeronav bench summary --readme README.md`), so the
//! README's figures are the benchmark's own output.

use std::fmt::Write;
use std::path::{Path, PathBuf};

use aeronav_core::navigator::PipelineKind;

use crate::error::{BenchError, Result};
use crate::report::{PipelineResult, Report};

/// The README section [`replace_section`] rewrites lies between these lines.
pub const BEGIN_MARKER: &str = "<!-- aeronav bench summary: begin -->";
pub const END_MARKER: &str = "<!-- aeronav bench summary: end -->";

/// A report and the name of its column.
pub struct Run {
    pub label: String,
    pub path: PathBuf,
    pub report: Report,
}

impl Run {
    /// Reads `bench.json` (or any `--json` copy); the column is named after its directory.
    pub fn load(path: &Path) -> Result<Run> {
        let text = std::fs::read_to_string(path).map_err(|e| BenchError::io(path, "read", e))?;
        let report: Report = serde_json::from_str(&text)
            .map_err(|e| BenchError::format(path, format!("not an aeronav bench report: {e}")))?;
        let label = path
            .parent()
            .and_then(Path::file_name)
            .map(|n| n.to_string_lossy().into_owned())
            .filter(|n| !n.is_empty())
            .unwrap_or_else(|| path.display().to_string());
        Ok(Run {
            label,
            path: path.to_path_buf(),
            report,
        })
    }
}

/// The median of the values present (`None` when there are none).
pub fn median(values: &[Option<f64>]) -> Option<f64> {
    let present: Vec<f64> = values.iter().flatten().copied().collect();
    crate::stats::median(&present)
}

/// Whether `value` meets a goal written like the report's (`≤ 0.7`, `≥ 0.4 (…)`).
pub fn meets(value: f64, goal: &str) -> Option<bool> {
    let goal = goal.trim();
    let (le, rest) = if let Some(r) = goal.strip_prefix('≤') {
        (true, r)
    } else if let Some(r) = goal.strip_prefix('≥') {
        (false, r)
    } else {
        return None;
    };
    let number: String = rest
        .trim_start()
        .chars()
        .take_while(|c| c.is_ascii_digit() || *c == '.')
        .collect();
    let bound: f64 = number.parse().ok()?;
    Some(if le { value <= bound } else { value >= bound })
}

fn pipeline(r: &Report, kind: PipelineKind) -> Option<&PipelineResult> {
    r.pipelines.iter().find(|p| p.pipeline == kind)
}

/// One row of the table: a value per run, shown with `fmt`, and the median.
struct Row {
    name: String,
    values: Vec<Option<f64>>,
    digits: usize,
}

fn rows(runs: &[Run]) -> Vec<Row> {
    let mut out = Vec::new();
    let mut add = |name: &str, digits: usize, f: &dyn Fn(&Report) -> Option<f64>| {
        out.push(Row {
            name: name.to_string(),
            values: runs.iter().map(|r| f(&r.report)).collect(),
            digits,
        });
    };
    add("load average at the start (1 min)", 2, &|r| {
        r.machine.load_average.map(|l| l[0])
    });
    for kind in [PipelineKind::AerialVla, PipelineKind::CityNav] {
        let k = kind.name();
        add(&format!("{k} step, aeronav (ms)"), 1, &|r| {
            pipeline(r, kind).map(|p| p.aeronav.median_total_ms)
        });
        add(&format!("{k} step, Python reference (ms)"), 1, &|r| {
            pipeline(r, kind).and_then(|p| p.python.as_ref().map(|x| x.median_total_ms))
        });
        add(&format!("{k} step, aeronav / Python"), 2, &|r| {
            pipeline(r, kind).and_then(|p| p.step_ratio)
        });
        add(
            &format!("{k} step, aeronav's graphs alone / Python"),
            2,
            &|r| pipeline(r, kind).and_then(|p| p.graph_floor()),
        );
        add(
            &format!("{k} plugins + glue, aeronav (% of the step)"),
            1,
            &|r| pipeline(r, kind).map(|p| p.aeronav.plugins_and_glue_share * 100.0),
        );
        add(
            &format!("{k} decision mismatches with the reference"),
            0,
            &|r| {
                pipeline(r, kind).and_then(|p| p.parity.as_ref().map(|x| x.mismatches.len() as f64))
            },
        );
    }
    add("aerialvla latency(t = 100) / latency(t = 1)", 2, &|r| {
        r.history.as_ref().and_then(|h| h.ratio_last_first)
    });
    add("cold start, aeronav (ms)", 0, &|r| {
        r.cold_start.as_ref().map(|c| c.aeronav.first_decision_ms)
    });
    add("cold start, aeronav, graph cache off (ms)", 0, &|r| {
        r.cold_start.as_ref().and_then(|c| {
            c.aeronav_no_graph_cache
                .as_ref()
                .map(|n| n.first_decision_ms)
        })
    });
    add("cold start, Python reference (ms)", 0, &|r| {
        r.cold_start
            .as_ref()
            .and_then(|c| c.python.as_ref().map(|p| p.first_decision_ms))
    });
    add(
        "cold start, Python reference, map images one per call (ms)",
        0,
        &|r| {
            r.cold_start.as_ref().and_then(|c| {
                c.python_map_one_image_per_call
                    .as_ref()
                    .map(|p| p.first_decision_ms)
            })
        },
    );
    add("peak RSS, aeronav (MiB)", 0, &|r| {
        r.cold_start.as_ref().and_then(|c| c.aeronav.peak_rss_mib)
    });
    add("peak RSS, aeronav, graph cache off (MiB)", 0, &|r| {
        r.cold_start.as_ref().and_then(|c| {
            c.aeronav_no_graph_cache
                .as_ref()
                .and_then(|n| n.peak_rss_mib)
        })
    });
    add("peak RSS, Python reference (MiB)", 0, &|r| {
        r.cold_start
            .as_ref()
            .and_then(|c| c.python.as_ref().and_then(|p| p.peak_rss_mib))
    });
    add(
        "peak RSS, Python reference, map images one per call (MiB)",
        0,
        &|r| {
            r.cold_start.as_ref().and_then(|c| {
                c.python_map_one_image_per_call
                    .as_ref()
                    .and_then(|p| p.peak_rss_mib)
            })
        },
    );
    add("fp32 peak, 1024³ MatMul on 2 threads (GFLOP/s)", 0, &|r| {
        r.vision.as_ref().map(|v| v.peak_gflops)
    });
    let graphs: Vec<(String, Option<String>)> = runs
        .first()
        .and_then(|r| r.report.vision.as_ref())
        .map(|v| {
            v.graphs
                .iter()
                .map(|g| (g.role.clone(), g.variant.clone()))
                .collect()
        })
        .unwrap_or_default();
    for (role, variant) in graphs {
        let name = match &variant {
            Some(v) => format!("{role} ({v}), % of the fp32 peak"),
            None => format!("{role}, % of the fp32 peak"),
        };
        add(&name, 0, &|r| {
            r.vision.as_ref().and_then(|v| {
                v.graphs
                    .iter()
                    .find(|g| g.role == role && g.variant == variant)
                    .map(|g| g.fraction_of_peak * 100.0)
            })
        });
    }
    for variant in std::iter::once("fp32").chain(crate::suite::FOUR_BIT_DECODERS) {
        add(&format!("{variant} decoder, decode (tokens/s)"), 1, &|r| {
            r.generation
                .iter()
                .find(|g| g.variant == variant)
                .map(|g| g.decode_tokens_per_s)
        });
        let follow_up = |r: &Report| {
            r.generation
                .iter()
                .find(|g| g.variant == variant && g.follow_up_prompt_tokens > 0)
                .cloned()
        };
        add(
            &format!("{variant} decoder, second question's prefill from scratch (ms)"),
            1,
            &|r| follow_up(r).map(|g| g.follow_up_prefill_ms),
        );
        add(
            &format!("{variant} decoder, second question's prefill reusing the first's (ms)"),
            1,
            &|r| follow_up(r).map(|g| g.follow_up_reused_prefill_ms),
        );
    }
    add("memory bandwidth, 2 threads (GB/s)", 1, &|r| {
        r.decoder_bound.as_ref().map(|d| d.bandwidth_gb_per_s)
    });
    for variant in crate::suite::FOUR_BIT_DECODERS {
        add(
            &format!("{variant} decode: bandwidth bound / measured"),
            2,
            &|r| {
                r.decoder_bounds
                    .iter()
                    .chain(&r.decoder_bound)
                    .find(|d| d.variant == variant)
                    .map(|d| d.ratio)
            },
        );
    }
    out
}

fn cell(v: Option<f64>, digits: usize) -> String {
    v.map_or("–".into(), |v| format!("{v:.digits$}"))
}

/// The markdown: where it was measured, the runs side by side, the targets on the medians.
pub fn markdown(runs: &[Run], command: &str) -> String {
    let mut s = String::new();
    let Some(first) = runs.first() else {
        return s;
    };
    let m = &first.report.machine;
    let _ = writeln!(
        s,
        "Measured on {} ({} CPUs{}), ONNX Runtime intra-op threads {}; Python reference: {}.",
        m.cpu_model,
        m.cpus,
        m.kernel
            .as_deref()
            .map(|k| format!(", Linux {k}"))
            .unwrap_or_default(),
        first.report.intra_op_threads,
        first
            .report
            .python
            .as_ref()
            .and_then(|p| p.as_str().map(str::to_string))
            .unwrap_or_else(|| "not run".into()),
    );
    let quick = runs.iter().filter(|r| r.report.quick).count();
    let _ = writeln!(
        s,
        "{} run{} of `aeronav bench`{} on bundle `{}`; generated by `{command}`.\n",
        runs.len(),
        if runs.len() == 1 { "" } else { "s" },
        if quick > 0 {
            format!(" ({quick} of them `--quick`)")
        } else {
            String::new()
        },
        first.report.bundle.display(),
    );
    let _ = write!(s, "| |");
    for r in runs {
        let _ = write!(s, " {} |", r.label);
    }
    let _ = writeln!(s, " median |");
    let _ = write!(s, "|---|");
    for _ in runs {
        let _ = write!(s, "---:|");
    }
    let _ = writeln!(s, "---:|");
    for row in rows(runs) {
        let _ = write!(s, "| {} |", row.name);
        for v in &row.values {
            let _ = write!(s, " {} |", cell(*v, row.digits));
        }
        let _ = writeln!(s, " **{}** |", cell(median(&row.values), row.digits));
    }
    let _ = writeln!(s, "\nThe issue's targets, on the medians above:\n");
    let _ = writeln!(s, "| target | median | goal | met |");
    let _ = writeln!(s, "|---|---:|---|---|");
    for t in &first.report.targets {
        let values: Vec<Option<f64>> = runs
            .iter()
            .map(|r| {
                r.report
                    .targets
                    .iter()
                    .find(|x| x.name == t.name)
                    .and_then(|x| x.value)
            })
            .collect();
        let med = median(&values);
        let met = med.and_then(|v| meets(v, &t.target));
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} |",
            t.name,
            cell(med, 3),
            t.target,
            match met {
                Some(true) => "yes",
                Some(false) => "**no**",
                None => "–",
            }
        );
    }
    s
}

/// `readme` with the text between [`BEGIN_MARKER`] and [`END_MARKER`] replaced by `section`.
pub fn replace_section(readme: &str, section: &str, path: &Path) -> Result<String> {
    let missing = |what: &str| {
        BenchError::format(
            path,
            format!("expected a line `{what}` around the benchmark section, found none"),
        )
    };
    let begin = readme
        .find(BEGIN_MARKER)
        .ok_or_else(|| missing(BEGIN_MARKER))?;
    let body = begin + BEGIN_MARKER.len();
    let end = body
        + readme[body..]
            .find(END_MARKER)
            .ok_or_else(|| missing(END_MARKER))?;
    Ok(format!(
        "{}\n{}{}",
        &readme[..body],
        section,
        &readme[end..]
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn median_of_odd_even_and_missing_values() {
        assert_eq!(median(&[Some(3.0), None, Some(1.0), Some(2.0)]), Some(2.0));
        assert_eq!(median(&[Some(4.0), Some(1.0)]), Some(2.5));
        assert_eq!(median(&[None, None]), None);
    }

    #[test]
    fn goals_are_read_with_their_direction() {
        assert_eq!(meets(0.69, "≤ 0.7"), Some(true));
        assert_eq!(meets(0.71, "≤ 0.7"), Some(false));
        assert_eq!(meets(0.586, "≥ 0.4 (or a faster int8 variant)"), Some(true));
        assert_eq!(meets(0.3, "≥ 0.4 (or a faster int8 variant)"), Some(false));
        assert_eq!(meets(1.0, "about 1"), None);
    }

    #[test]
    fn the_section_between_the_markers_is_replaced_and_the_rest_kept() {
        let readme = format!("# T\nintro\n{BEGIN_MARKER}\nold\ntable\n{END_MARKER}\nafter\n");
        let out = replace_section(&readme, "new\n", Path::new("README.md")).unwrap();
        assert_eq!(
            out,
            format!("# T\nintro\n{BEGIN_MARKER}\nnew\n{END_MARKER}\nafter\n")
        );
        // Idempotent: replacing again gives the same text.
        assert_eq!(
            replace_section(&out, "new\n", Path::new("README.md")).unwrap(),
            out
        );
        let err = replace_section("no markers", "x", Path::new("README.md")).unwrap_err();
        assert!(err.to_string().contains("README.md") && err.to_string().contains(BEGIN_MARKER));
    }
}
