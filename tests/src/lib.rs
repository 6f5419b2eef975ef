//! Helpers shared by the workspace-level integration tests: locating the built binary, plugins and test bundles.
