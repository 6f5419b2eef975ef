//! `aeronav plugins list [--bundle DIR] [--json]`: what the plugin search path holds.
//!
//! The search path is the bundle directory (when given), the directory of this binary, then each
//! directory of `AERONAV_PLUGIN_PATH`. The table (or, with `--json`, a JSON array on stdout) lists
//! every usable plugin with its kind, id, version, ABI version, path and sha256 (JSON only); files
//! that look like libraries but are not usable plugins are reported on stderr with the reason.

use aeronav_plugin_host::{Discovery, PluginSearchPath};
use std::io::{self, Write};
use std::path::Path;

/// Scans the search path for `bundle` and prints what it found.
pub fn plugins_list(bundle: Option<&Path>, json: bool) -> Result<(), Box<dyn std::error::Error>> {
    let discovery = PluginSearchPath::new(bundle).discover();
    let stdout = io::stdout();
    let stderr = io::stderr();
    write_plugins_list(&discovery, json, &mut stdout.lock(), &mut stderr.lock())?;
    Ok(())
}

/// The printing half of [`plugins_list`], for any writers.
pub fn write_plugins_list(
    discovery: &Discovery,
    json: bool,
    out: &mut dyn Write,
    err: &mut dyn Write,
) -> io::Result<()> {
    if json {
        let list: Vec<serde_json::Value> = discovery
            .plugins
            .iter()
            .map(|p| {
                serde_json::json!({
                    "kind": p.kind,
                    "id": p.id,
                    "version": p.version,
                    "abi_version": p.abi_version,
                    "path": p.path,
                    "sha256": p.sha256,
                })
            })
            .collect();
        serde_json::to_writer_pretty(&mut *out, &list)?;
        writeln!(out)?;
    } else if discovery.plugins.is_empty() {
        writeln!(out, "no plugins found")?;
    } else {
        let headers = ["KIND", "ID", "VERSION", "ABI", "PATH"];
        let rows: Vec<[String; 5]> = discovery
            .plugins
            .iter()
            .map(|p| {
                [
                    p.kind.to_string(),
                    p.id.clone(),
                    p.version.clone(),
                    p.abi_version.to_string(),
                    p.path.display().to_string(),
                ]
            })
            .collect();
        let mut widths = headers.map(str::len);
        for row in &rows {
            for (w, cell) in widths.iter_mut().zip(row) {
                *w = (*w).max(cell.chars().count());
            }
        }
        let line = |cells: [&str; 5]| -> String {
            let mut s = String::new();
            for (i, (cell, w)) in cells.iter().zip(widths).enumerate() {
                if i + 1 == cells.len() {
                    s.push_str(cell);
                } else {
                    s.push_str(&format!("{cell:<w$}  "));
                }
            }
            s
        };
        writeln!(out, "{}", line(headers))?;
        for row in &rows {
            writeln!(out, "{}", line(row.each_ref().map(String::as_str)))?;
        }
    }
    let searched: Vec<String> = discovery
        .searched
        .iter()
        .map(|d| d.display().to_string())
        .collect();
    if !json {
        writeln!(out, "searched: {}", searched.join(", "))?;
    }
    for r in &discovery.rejected {
        writeln!(err, "rejected: {}", r.reason)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use aeronav_plugin_host::{PluginInfo, PluginKind, Rejected};
    use std::path::PathBuf;

    fn sample() -> Discovery {
        Discovery {
            plugins: vec![
                PluginInfo {
                    kind: PluginKind::MapBuilder,
                    id: "aeronav.hstf".into(),
                    version: "0.1.0".into(),
                    abi_version: 1,
                    struct_size: 72,
                    path: PathBuf::from("/p/libaeronav_hstf.so"),
                    sha256: "ab".repeat(32),
                },
                PluginInfo {
                    kind: PluginKind::ActionGrouping,
                    id: "aeronav.action_grouping".into(),
                    version: "0.1.0".into(),
                    abi_version: 1,
                    struct_size: 72,
                    path: PathBuf::from("/p/libaeronav_action_grouping.so"),
                    sha256: "cd".repeat(32),
                },
            ],
            rejected: vec![Rejected {
                path: PathBuf::from("/p/libx.so"),
                reason: "/p/libx.so: not an aeronav plugin".into(),
            }],
            searched: vec![PathBuf::from("/p"), PathBuf::from("/q")],
        }
    }

    #[test]
    fn table_and_json() {
        let (mut out, mut err) = (Vec::new(), Vec::new());
        write_plugins_list(&sample(), false, &mut out, &mut err).unwrap();
        assert_eq!(
            String::from_utf8(out).unwrap(),
            "\
KIND             ID                       VERSION  ABI  PATH
map_builder      aeronav.hstf             0.1.0    1    /p/libaeronav_hstf.so
action_grouping  aeronav.action_grouping  0.1.0    1    /p/libaeronav_action_grouping.so
searched: /p, /q
"
        );
        assert_eq!(
            String::from_utf8(err).unwrap(),
            "rejected: /p/libx.so: not an aeronav plugin\n"
        );

        let (mut out, mut err) = (Vec::new(), Vec::new());
        write_plugins_list(&sample(), true, &mut out, &mut err).unwrap();
        let v: serde_json::Value = serde_json::from_slice(&out).unwrap();
        assert_eq!(v[0]["kind"], "map_builder");
        assert_eq!(v[1]["id"], "aeronav.action_grouping");
        assert_eq!(v[1]["abi_version"], 1);
        assert_eq!(v[0]["path"], "/p/libaeronav_hstf.so");
        assert_eq!(v.as_array().unwrap().len(), 2);
        assert!(!err.is_empty());
    }
}
