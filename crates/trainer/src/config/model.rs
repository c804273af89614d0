//! `[model]`: the network's configuration itself, `model::M2DepthConfig` and its parts (serde: a missing key takes
//! its default, an unknown key is refused with its name). Every field, its default and the paper's equation or
//! section it concerns: `configs/reference.toml`. An optional part (`fpe`, `side_view_attention`, `dfm`,
//! `cost_crafter`, `mdr`) is `false` (off), `true` (on, its defaults) or a table of its settings.
//!
//! The keys recipes used before `[model]` was the network's configuration still load: [`upgrade_legacy_keys`]
//! rewrites them, file by file, before `extends` merges them.

use model::M2DepthConfig;
use model::dfm::PriorSource;

use crate::error::FieldError;

/// `[model]` keys of the smaller recipe type `[model]` once was, and where each now lives.
const LEGACY_KEYS: [(&str, &str); 6] = [
    ("cost_crafter = \"full\" | \"mono_volume\" | \"bin_attention\" | \"off\"", "[model.cost_crafter] (or false)"),
    ("mdr_iterations", "[model.mdr] iterations"),
    ("mdr_test_iterations", "[model.mdr] test_iterations"),
    ("mono_prior = \"dfm\" | \"precomputed\"", "[model.mono_prior] source"),
    ("dfm_weights", "[model.dfm] weights"),
    ("mdr, side_view_attention = true | false", "the same keys, unchanged (an optional part)"),
];

/// The old keys and their new places, for documentation and messages.
pub fn legacy_keys() -> &'static [(&'static str, &'static str)] {
    &LEGACY_KEYS
}

/// Rewrites the old `[model]` keys of one recipe file into the network configuration's (see [`legacy_keys`]);
/// the file's other keys are left as they are.
pub fn upgrade_legacy_keys(recipe: &mut toml::Table) {
    use toml::Value::{Boolean, String as Str, Table};
    let Some(Table(m)) = recipe.get_mut("model") else { return };
    if let Some(Str(mode)) = m.get("cost_crafter").cloned() {
        let halves = match mode.as_str() {
            "full" => Some((true, true)),
            "mono_volume" => Some((true, false)),
            "bin_attention" => Some((false, true)),
            "off" => None,
            // Anything else is left for serde to refuse, naming the field.
            _ => return,
        };
        let value = match halves {
            Some((mv, bm)) => {
                let mut t = toml::Table::new();
                t.insert("mono_volume".into(), Boolean(mv));
                t.insert("bin_attention".into(), Boolean(bm));
                Table(t)
            }
            None => Boolean(false),
        };
        m.insert("cost_crafter".into(), value);
    }
    // K per stage: into `[model.mdr]`, unless the same file switches MDR off (the old type ignored K then).
    for (old, new) in [("mdr_iterations", "iterations"), ("mdr_test_iterations", "test_iterations")] {
        let Some(k) = m.remove(old) else { continue };
        match m.entry("mdr").or_insert(Boolean(true)) {
            Boolean(false) => {}
            mdr @ Boolean(true) => {
                let mut t = toml::Table::new();
                t.insert(new.into(), k);
                *mdr = Table(t);
            }
            Table(t) => {
                t.insert(new.into(), k);
            }
            _ => {}
        }
    }
    if let Some(Str(source)) = m.get("mono_prior").cloned() {
        let mut t = toml::Table::new();
        t.insert("source".into(), Str(source));
        m.insert("mono_prior".into(), Table(t));
    }
    if let Some(weights) = m.remove("dfm_weights") {
        match m.entry("dfm").or_insert(Boolean(true)) {
            dfm @ Boolean(true) => {
                let mut t = toml::Table::new();
                t.insert("weights".into(), weights);
                *dfm = Table(t);
            }
            Table(t) => {
                t.insert("weights".into(), weights);
            }
            _ => {}
        }
    }
}

/// Whether the network needs its DFM: for side-view attention's tokens or for D_mono.
pub fn needs_dfm(model: &M2DepthConfig) -> bool {
    model.side_view_attention.is_some() || model.mono_prior.source == PriorSource::Dfm
}

/// The DAv2-Small weights file the recipe names (`[model.dfm] weights`).
pub fn dfm_weights(model: &M2DepthConfig) -> Option<&std::path::Path> {
    model.dfm.as_ref().and_then(|d| d.weights.as_deref())
}

/// Checks the network configuration (errors name the field as `model.<field>`), K while MDR is on, and the
/// weights path.
pub fn validate(model: &M2DepthConfig) -> Result<(), FieldError> {
    if let Some(mdr) = &model.mdr {
        if mdr.iterations.contains(&0) {
            return Err(FieldError::new(
                "model.mdr.iterations",
                format!("must be ≥ 1 at every stage while MDR is on, got {:?}", mdr.iterations),
            ));
        }
        if mdr.test_iterations.is_some_and(|k| k.contains(&0)) {
            return Err(FieldError::new(
                "model.mdr.test_iterations",
                format!("must be ≥ 1 at every stage, got {:?}", mdr.test_iterations),
            ));
        }
    }
    if model.dfm.is_none() && needs_dfm(model) {
        return Err(FieldError::new(
            "model.dfm",
            "is off, but side-view attention or mono_prior.source = \"dfm\" needs it".to_string(),
        ));
    }
    if let Some(p) = dfm_weights(model)
        && !p.is_file()
    {
        return Err(FieldError::new("model.dfm.weights", format!("{} does not exist", p.display())));
    }
    model.validate().map_err(|e| match e {
        model::ModelError::Config { field, reason } => FieldError::new(format!("model.{field}"), reason),
        other => FieldError::new("model", other.to_string()),
    })
}

/// Recipe warnings that do not stop a run: stages where MDR trains with K = 1. There the EMA confidence head
/// g_ψ (and α) gets no gradient — C_1 gates no later iteration and no loss reads it — so C_K of that stage mixes
/// an untrained head into C_0. Validation and `m2depth fuse` use C_K as they do at every stage (the returned
/// confidence is the stages' mean, `FinalConfidence`); the warning says so rather than changing that.
pub fn warnings(model: &M2DepthConfig) -> Vec<String> {
    let Some(mdr) = &model.mdr else { return Vec::new() };
    let stages: Vec<String> =
        mdr.iterations.iter().enumerate().filter(|(_, k)| **k == 1).map(|(l, _)| (l + 1).to_string()).collect();
    if stages.is_empty() {
        return Vec::new();
    }
    vec![format!(
        "model.mdr.iterations = {:?}: with K = 1 at stage {} MDR's confidence head g_ψ and α get no gradient \
         (C_1 gates no later iteration and no loss reads it), so that stage's final confidence C_K, which \
         validation and `m2depth fuse` use, mixes an untrained head into C_0 = max_D PV; train with K ≥ 2 there \
         for a learnt confidence",
        mdr.iterations,
        stages.join(", ")
    )]
}
