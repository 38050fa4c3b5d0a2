//! The `export` stage: the dataset folder (per-split Parquet tables under the SMPL-X
//! parameter names, scenes and objects as glTF) and its card.

pub mod export;

pub use export::{frames_schema, sequences_schema, Export};

/// Registers `export`.
pub fn register(r: &mut pipeline::Registry) {
    r.register(Export);
}

/// The tables the dataset is made of.
pub fn schemas() -> Vec<pipeline::table::TableSchema> {
    vec![sequences_schema(), frames_schema()]
}
