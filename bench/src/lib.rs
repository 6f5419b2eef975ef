//! Benchmarks of aeronav: per-stage latency, generation speed, memory, and the side-by-side Python reference.
