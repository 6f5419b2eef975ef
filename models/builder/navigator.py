"""The navigator's part of a bundle manifest: which plugin does each non-neural job (picked by id
per kind, Nav2-style) with its configuration, and the pipeline parameters the runtime reads.

The AerialVLA numbers follow the built-in world's AVDN-style views: the view side is twice the
altitude (a 90° nadir camera), so altitudes of 20–200 m see 40–400 m, AVDN's range.
"""

from __future__ import annotations


def add_navigator(manifest: dict, *, tile_size: int, feature_cells: int, max_temporal_index: int,
                  question_budget: int = 3, stop_threshold: float = 0.5) -> None:
    """`question_budget`: the default bundle's trained policy asks at most once per step of its
    10-step episodes, so it gets 10; the tiny test bundle keeps 3. `stop_threshold`: the default
    bundle's was chosen on val-unseen episodes (models/training/README.md)."""
    manifest["plugins"] = {
        "map_builder": {"id": "aeronav.hstf", "config": {
            "meters_per_pixel": 1.0, "max_extent_m": 1536, "pose_size": "altitude", "side_per_altitude": 2.0,
            "ground_z_m": 0.0, "tile_size": tile_size, "max_tiles": 4, "feature_cells_per_tile": feature_cells,
            "emit_region": False}},
        "history_cropper": {"id": "aeronav.sta", "config": {
            "radii": [1, 2, 3], "pool_grid": [2, 2], "max_history": 32, "history_overflow": "sliding"}},
        "decision": {"id": "aeronav.pnaq", "config": {
            "variant": "paper", "stop_threshold": stop_threshold, "horizontal_scale_m": 50.0, "vertical_scale_m": 10.0, "max_horizontal_m": 100.0,
            "max_vertical_m": 40.0, "min_z_m": 20.0, "max_z_m": 200.0, "max_steps": 15, "question_budget": question_budget,
            "min_steps_between_questions": 1}},
        "action_grouping": {"id": "aeronav.action_grouping", "config": {
            "history_size": 16, "history_mode": "reset", "on_invalid": "repair"}},
    }
    manifest["pipelines"] = {
        "aerialvla": {"max_temporal_index": max_temporal_index, "question_max_tokens": 40},
        "citynav": {"max_steps": 200, "min_z_m": 5.0, "max_z_m": 300.0},
    }
