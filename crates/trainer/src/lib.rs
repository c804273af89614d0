//! M2Depth training: losses (paper §III-C), TOML recipes, the training loop with checkpoints and resume,
//! TensorBoard logs, and model export.

pub mod batch_norm;
pub mod checkpoint;
pub mod config;
pub mod data_pipeline;
pub mod error;
pub mod executor;
pub mod export;
pub mod lock;
pub mod losses;
pub mod model_build;
pub mod nonfinite;
pub mod optimizer;
pub mod progress;
pub mod run;
pub mod schedule;
pub mod setup;
pub mod tensorboard;
pub mod train_step;
pub mod transfer;
pub mod validation;
pub mod visuals;

#[cfg(test)]
pub(crate) mod test_support;

pub use config::TrainConfig;
pub use error::TrainerError;
pub use run::{RunOptions, Summary};
pub use setup::{RunStart, train};

#[cfg(test)]
mod tests {
    use std::collections::{BTreeMap, BTreeSet};
    use std::path::Path;

    /// The top-level modules each top-level module's non-test code names through `crate::`.
    fn module_imports() -> BTreeMap<String, BTreeSet<String>> {
        let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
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
            let top =
                rel.components().next().unwrap().as_os_str().to_string_lossy().trim_end_matches(".rs").to_string();
            let name = rel.file_name().unwrap().to_string_lossy();
            if ["lib", "main", "commands", "test_support"].contains(&top.as_str()) || name == "tests.rs" {
                continue;
            }
            let text = std::fs::read_to_string(&file).unwrap();
            let code = text.split("#[cfg(test)]").next().unwrap();
            for (at, _) in code.match_indices("crate::") {
                let used: String = code[at + 7..].chars().take_while(|c| c.is_ascii_lowercase() || *c == '_').collect();
                if !used.is_empty() && used != top {
                    imports.entry(top.clone()).or_default().insert(used);
                }
            }
        }
        imports
    }

    #[test]
    fn the_modules_have_no_import_cycle() {
        let imports = module_imports();
        assert!(imports.get("run").is_some_and(|i| i.contains("executor")), "the scan finds no imports: {imports:?}");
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
