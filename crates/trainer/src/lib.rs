//! M2Depth training: losses (paper §III-C), TOML recipes, the training loop with checkpoints and resume,
//! TensorBoard logs, and model export.
//!
//! The folders follow the loop: [`config`] (the recipe) → [`data_pipeline`] (splits, epoch order, background
//! loading) → [`run`] (set-up, the loop, the summary) → [`step`] (one optimizer step: forward, losses, backward,
//! the NaN/inf guard, clipping and update, the schedule) → [`validation`] (held-out split, generated families,
//! BatchNorm statistics, pictures) → [`run_dir`] (checkpoints, lock, TensorBoard, export). [`error`] holds the
//! crate's error types; the binary's subcommands are in `commands/`.
#![warn(missing_docs)]

pub mod config;
pub mod data_pipeline;
pub mod error;
pub mod run;
pub mod run_dir;
pub mod step;
pub mod validation;

/// The paths these modules had before they were grouped by the loop; `tests/train_e2e.rs` uses them.
pub use run_dir::{lock, tensorboard};

#[cfg(test)]
pub(crate) mod test_support;

pub use config::TrainConfig;
pub use error::TrainerError;
pub use run::setup::{RunStart, train};
pub use run::training_loop::{RunOptions, Summary};

#[cfg(test)]
mod tests {
    use std::collections::{BTreeMap, BTreeSet};
    use std::path::Path;

    /// The folders that group modules by the loop (`run/`, `step/`, …): a module inside one is named `room::module`.
    const ROOMS: [&str; 4] = ["run", "run_dir", "step", "validation"];

    /// The module a `crate::` path names: `room::module` inside a room, else its first segment; a room's own items
    /// (`crate::run::{…}`) are the room.
    fn module_of_path(path: &str) -> String {
        let ident = |s: &str| -> String { s.chars().take_while(|c| c.is_ascii_lowercase() || *c == '_').collect() };
        let first = ident(path);
        let rest = &path[first.len()..];
        match rest.strip_prefix("::").map(ident) {
            Some(second) if ROOMS.contains(&first.as_str()) && !second.is_empty() => format!("{first}::{second}"),
            _ => first,
        }
    }

    /// The modules each module's non-test code names through `crate::` (a module: a top-level file or folder, or
    /// a file or folder inside a room).
    fn module_imports() -> BTreeMap<String, BTreeSet<String>> {
        let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
        for room in ROOMS {
            assert!(src.join(room).join("mod.rs").is_file(), "the room {room}/ is gone: update ROOMS");
        }
        let mut files = Vec::new();
        let mut dirs = vec![src.clone()];
        while let Some(dir) = dirs.pop() {
            for entry in std::fs::read_dir(&dir).unwrap() {
                let path = entry.unwrap().path();
                if path.is_dir() {
                    dirs.push(path);
                } else if path.extension().is_some_and(|e| e == "rs") {
                    files.push(path);
                }
            }
        }
        let mut imports: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
        for file in files {
            let rel = file.strip_prefix(&src).unwrap();
            let segments: Vec<String> =
                rel.components().map(|c| c.as_os_str().to_string_lossy().trim_end_matches(".rs").to_string()).collect();
            let module =
                module_of_path(&segments.iter().filter(|s| *s != "mod").cloned().collect::<Vec<_>>().join("::"));
            let top = &segments[0];
            let name = rel.file_name().unwrap().to_string_lossy();
            if ["lib", "main", "commands", "test_support"].contains(&top.as_str()) || name == "tests.rs" {
                continue;
            }
            let text = std::fs::read_to_string(&file).unwrap();
            let code = text.split("#[cfg(test)]").next().unwrap();
            for (at, _) in code.match_indices("crate::") {
                let used = module_of_path(&code[at + 7..]);
                if !used.is_empty() && used != module {
                    imports.entry(module.clone()).or_default().insert(used);
                }
            }
        }
        imports
    }

    #[test]
    fn a_path_names_its_module() {
        assert_eq!(module_of_path("step::executor::Executor;"), "step::executor");
        assert_eq!(module_of_path("step::losses::l1::masked_l1"), "step::losses");
        assert_eq!(module_of_path("config::TrainConfig"), "config");
        assert_eq!(module_of_path("run::{setup, training_loop}"), "run");
    }

    #[test]
    fn the_modules_have_no_import_cycle() {
        let imports = module_imports();
        assert!(
            imports.get("run::training_loop").is_some_and(|i| i.contains("step::executor")),
            "the scan finds no imports: {imports:?}"
        );
        for start in imports.keys() {
            let mut seen = BTreeSet::new();
            let mut todo: Vec<&String> = imports[start].iter().collect();
            while let Some(module) = todo.pop() {
                assert_ne!(module, start, "{start} imports itself through a cycle: {imports:?}");
                if seen.insert(module.clone()) {
                    todo.extend(imports.get(module).into_iter().flatten());
                }
            }
        }
    }
}
