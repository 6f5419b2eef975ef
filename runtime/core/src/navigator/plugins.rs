//! Opening the plugins a pipeline needs from the bundle's `plugins` table, once per navigator;
//! each episode instantiates its own.

use std::collections::BTreeMap;
use std::path::PathBuf;

use aeronav_plugin_host::{
    PluginError, PluginInstance, PluginLibrary, PluginSearchPath, PluginSpec,
};

use super::PipelineKind;
use crate::bundle::Bundle;
use crate::error::{Error, Result};

/// The plugin kinds each pipeline uses.
pub fn kinds_for(pipeline: PipelineKind) -> &'static [&'static str] {
    match pipeline {
        PipelineKind::AerialVla => &["map_builder", "history_cropper", "decision"],
        PipelineKind::CityNav => &["action_grouping"],
    }
}

pub(crate) fn plugin_err(kind: &str, e: PluginError) -> Error {
    Error::Plugin(format!("{kind}: {e}"))
}

/// Opened plugin libraries, by kind, with the configuration the manifest gives them.
pub struct NavigatorPlugins {
    libraries: BTreeMap<String, (PluginLibrary, PluginSpec)>,
    pub search_dirs: Vec<PathBuf>,
}

impl NavigatorPlugins {
    pub fn open(
        bundle: &Bundle,
        pipeline: PipelineKind,
        extra_dirs: &[PathBuf],
        overrides: &BTreeMap<String, serde_json::Value>,
    ) -> Result<NavigatorPlugins> {
        let standard = PluginSearchPath::new(Some(&bundle.dir));
        let search = PluginSearchPath::from_dirs(
            standard
                .dirs()
                .iter()
                .cloned()
                .chain(extra_dirs.iter().cloned()),
        );
        let mut libraries = BTreeMap::new();
        for kind in kinds_for(pipeline) {
            let entry = bundle.manifest.plugins.get(*kind).ok_or_else(|| Error::Manifest {
                bundle: bundle.dir.clone(),
                message: format!(
                    "field `plugins.{kind}`: the {pipeline} pipeline needs a {kind} plugin, found none"
                ),
            })?;
            let mut spec =
                PluginSpec::from_manifest_entry(kind, entry).map_err(|e| Error::Manifest {
                    bundle: bundle.dir.clone(),
                    message: e.to_string(),
                })?;
            if let Some(extra) = overrides.get(*kind) {
                spec.config = merged(&spec.config, extra);
            }
            let library = search.open(&spec).map_err(|e| plugin_err(kind, e))?;
            // Configuration errors surface now, at load, not in the middle of an episode.
            drop(
                library
                    .instantiate(&spec.config)
                    .map_err(|e| plugin_err(kind, e))?,
            );
            libraries.insert(kind.to_string(), (library, spec));
        }
        Ok(NavigatorPlugins {
            libraries,
            search_dirs: search.dirs().to_vec(),
        })
    }

    /// A fresh instance of the `kind` plugin, with `overrides` merged into its configuration.
    pub fn instantiate(&self, kind: &str, overrides: &serde_json::Value) -> Result<PluginInstance> {
        let (library, spec) = self
            .libraries
            .get(kind)
            .ok_or_else(|| Error::Plugin(format!("{kind}: not opened")))?;
        library
            .instantiate(&merged(&spec.config, overrides))
            .map_err(|e| plugin_err(kind, e))
    }

    pub fn spec(&self, kind: &str) -> Option<&PluginSpec> {
        self.libraries.get(kind).map(|(_, s)| s)
    }
}

/// `base` with the fields of `extra` replacing its own (both JSON objects; null counts as empty).
fn merged(base: &serde_json::Value, extra: &serde_json::Value) -> serde_json::Value {
    let mut out = match base {
        serde_json::Value::Null => serde_json::Value::Object(Default::default()),
        other => other.clone(),
    };
    if let (Some(obj), Some(extra)) = (out.as_object_mut(), extra.as_object()) {
        for (k, v) in extra {
            obj.insert(k.clone(), v.clone());
        }
    }
    out
}
