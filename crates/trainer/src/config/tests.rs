//! Configs parse, every shipped recipe validates, and wrong values fail with the field's name.

use super::*;
use ::model::cost_crafter::{
    BinAttentionConfig, BinSpacing, Broadcast, CostCrafterConfig, MultiViewVolume, OrdinalBias, ProjectionActivation,
};
use ::model::dfm::{DepthAnythingConfig, PriorRange};
use ::model::features::{AttentionKind, FpeConfig, FpeDepth, FpePlacement, SideViewAttentionConfig};
use ::model::mdr::{MdrConfig, MonoInit, MonoUpsampling};

fn repo() -> PathBuf {
    crate::test_support::manifest_dir().join("../..")
}

fn quickstart_with(edit: impl FnOnce(&mut toml::Table)) -> String {
    let mut t: toml::Table = toml::from_str(QUICKSTART_TOML).unwrap();
    edit(&mut t);
    toml::to_string(&t).unwrap()
}

fn section<'a>(t: &'a mut toml::Table, name: &str) -> &'a mut toml::Table {
    t.get_mut(name).and_then(|v| v.as_table_mut()).unwrap()
}

fn field_error(text: &str) -> (String, String) {
    match TrainConfig::from_toml(text, "test.toml").unwrap_err() {
        TrainerError::InvalidField { file, field, message } => {
            assert_eq!(file, "test.toml");
            (field, message)
        }
        other => panic!("expected a field error, got {other}"),
    }
}

#[test]
fn embedded_quickstart_is_valid() {
    let c = TrainConfig::quickstart();
    assert_eq!(c.data.kind, DatasetKind::Synthetic);
    assert!(c.model.mdr.is_some());
    assert_eq!(c.data.height % 64, 0);
    assert_eq!(c.run_dir(), PathBuf::from("runs/quickstart"));
}

#[test]
fn the_quickstart_trains_on_varied_scenes_and_validates_a_transfer_family() {
    let c = TrainConfig::quickstart();
    assert!(c.data.synthetic.varied && c.data.synthetic.transfer_scenes > 0);
    assert!(!c.data.augment, "augmentation did not help the transfer family (docs/BENCHMARKS.md)");
    assert_eq!(c.data.synth_config(false).variety, Some(::data::synth::SynthVariety::training()));
    assert_eq!(c.data.synth_config(true).variety, Some(::data::synth::SynthVariety::training()));
    assert_eq!(c.data.transfer_synth_config().variety, Some(::data::synth::SynthVariety::transfer()));
    assert_eq!(c.data.transfer_root(), Some(PathBuf::from("datasets/synthetic/transfer")));
    // Without transfer scenes there is no transfer split.
    let text = quickstart_with(|t| {
        section(section(t, "data"), "synthetic").insert("transfer_scenes".into(), toml::Value::Integer(0));
    });
    assert_eq!(TrainConfig::from_toml(&text, "test.toml").unwrap().data.transfer_root(), None);
}

#[test]
fn the_quickstart_validates_every_stress_family_in_folders_and_seeds_of_their_own() {
    use ::data::synth::StressFamily;
    let c = TrainConfig::quickstart();
    assert_eq!(c.data.stress_families(), StressFamily::ALL, "every family, in the order of StressFamily::ALL");
    let local = c.data.stress_synth_config(StressFamily::LocalField);
    let textureless = c.data.stress_synth_config(StressFamily::Textureless);
    let held_out = c.data.synth_config(true);
    let expect = StressFamily::LocalField.configure(::data::synth::SynthConfig { seed: 14, scenes: 1, ..held_out });
    assert_eq!(local, expect, "the held-out split's settings, the family's changes, seed 0 + 10 + its index");
    assert_eq!(textureless.seed, 10);
    assert_eq!(local.scenes, 1);
    assert_eq!(c.data.stress_root(StressFamily::LocalField), PathBuf::from("datasets/synthetic/stress/local_field"));
    // A name that is no family is refused with the names it knows; none named and zero scenes is fine, named and
    // zero is not.
    let bad = quickstart_with(|t| {
        let names = toml::Value::Array(vec!["textureles".into()]);
        section(section(t, "data"), "synthetic").insert("stress_families".into(), names);
    });
    let err = TrainConfig::from_toml(&bad, "test.toml").unwrap_err().to_string();
    assert!(err.contains("textureles") && err.contains("textureless"), "{err}");
    let zero = quickstart_with(|t| {
        section(section(t, "data"), "synthetic").insert("stress_scenes".into(), toml::Value::Integer(0));
    });
    let err = TrainConfig::from_toml(&zero, "test.toml").unwrap_err().to_string();
    assert!(err.contains("data.synthetic.stress_scenes"), "{err}");
}

#[test]
fn unknown_keys_are_rejected_with_their_name() {
    let text = quickstart_with(|t| {
        section(t, "optim").insert("learning_rate".into(), toml::Value::Float(0.1));
    });
    match TrainConfig::from_toml(&text, "test.toml").unwrap_err() {
        TrainerError::ConfigSyntax { file, source } => {
            assert_eq!(file, "test.toml");
            assert!(source.to_string().contains("learning_rate"), "{source}");
        }
        other => panic!("{other}"),
    }
}

#[test]
fn bad_numbers_name_their_field() {
    let cases: Vec<(&str, &str, toml::Value, &str)> = vec![
        ("optim", "lr", toml::Value::Float(-1.0), "optim.lr"),
        ("optim", "batch_size", toml::Value::Integer(0), "optim.batch_size"),
        ("optim", "beta2", toml::Value::Float(1.0), "optim.beta2"),
        ("data", "height", toml::Value::Integer(100), "data.height"),
        ("data", "views", toml::Value::Integer(1), "data.views"),
        ("loss", "mutual_decay", toml::Value::Float(0.0), "loss.mutual_decay"),
        ("checkpoint", "keep_last", toml::Value::Integer(0), "checkpoint.keep_last"),
    ];
    for (sec, key, value, field) in cases {
        let text = quickstart_with(|t| {
            section(t, sec).insert(key.into(), value);
        });
        let (got, message) = field_error(&text);
        assert_eq!(got, field, "{message}");
        let shown = TrainConfig::from_toml(&text, "test.toml").unwrap_err().to_string();
        assert!(shown.starts_with("test.toml: `") && shown.contains(field), "{shown}");
    }
}

#[test]
fn mdr_recompute_is_refused_where_it_cannot_work() {
    let recompute = |t: &mut toml::Table| {
        section(t, "run").insert("mdr_recompute".into(), toml::Value::Boolean(true));
    };
    let ok = quickstart_with(recompute);
    assert!(TrainConfig::from_toml(&ok, "test.toml").is_ok_and(|c| c.run.mdr_recompute));
    let with_checkpointing = quickstart_with(|t| {
        recompute(t);
        section(t, "run").insert("gradient_checkpointing".into(), toml::Value::Boolean(true));
    });
    let (field, message) = field_error(&with_checkpointing);
    assert_eq!(field, "run.mdr_recompute");
    assert!(message.contains("gradient_checkpointing"), "{message}");
    let without_mutual = quickstart_with(|t| {
        recompute(t);
        section(t, "loss").insert("lambda_mut".into(), toml::Value::Float(0.0));
    });
    let (field, message) = field_error(&without_mutual);
    assert_eq!(field, "run.mdr_recompute");
    assert!(message.contains("lambda_mut"), "{message}");
}

#[test]
fn missing_dataset_root_fails_fast() {
    let text = quickstart_with(|t| {
        let data = section(t, "data");
        data.insert("kind".into(), toml::Value::String("dtu".into()));
        data.insert("root".into(), toml::Value::String("/nonexistent/dtu_training".into()));
    });
    let (field, message) = field_error(&text);
    assert_eq!(field, "data.root");
    assert!(message.contains("/nonexistent/dtu_training"), "{message}");
}

#[test]
fn ddp_is_refused_with_its_reason() {
    let text = quickstart_with(|t| {
        let run = section(t, "run");
        run.insert("parallel".into(), toml::Value::String("ddp".into()));
        run.insert("devices".into(), toml::Value::Array(vec![toml::Value::Integer(0), toml::Value::Integer(1)]));
    });
    let (field, message) = field_error(&text);
    assert_eq!(field, "run.parallel");
    assert!(message.contains("multi"), "{message}");
}

#[test]
fn multistep_needs_increasing_milestones() {
    let text = quickstart_with(|t| {
        let optim = section(t, "optim");
        let schedule = optim.get_mut("schedule").and_then(|v| v.as_table_mut()).unwrap();
        schedule.insert("kind".into(), toml::Value::String("multistep".into()));
        schedule
            .insert("milestones".into(), toml::Value::Array(vec![toml::Value::Integer(3), toml::Value::Integer(2)]));
    });
    assert_eq!(field_error(&text).0, "optim.schedule.milestones");
}

#[test]
fn every_shipped_recipe_parses() {
    // Parsing and value checks only: the real datasets are not on this machine, so a missing `data.root` is
    // the one error accepted.
    let mut seen = 0;
    let dirs = [repo().join("configs"), repo().join("configs/ablation"), repo().join("configs/experiments")];
    for path in dirs.iter().flat_map(|d| std::fs::read_dir(d).unwrap()).map(|e| e.unwrap().path()) {
        if path.extension().is_none_or(|e| e != "toml") {
            continue;
        }
        seen += 1;
        match TrainConfig::load(&path) {
            Ok(_) => {}
            Err(TrainerError::InvalidField { field, .. }) if field == "data.root" || field == "run.init_from" => {}
            Err(e) => panic!("{e}"),
        }
    }
    assert!(seen >= 3 + 8 + 5 + 5, "{seen} recipes");
}

/// `r`, a quickstart-size experiment of Table V's row `name`, has exactly that row's switches
/// (configs/ablation/table5-`name`.toml): its FPE and Cost-Crafter, MDR on or off (with the quickstart's K),
/// its L_mut form and λ_ord.
fn assert_rows_switches(r: &TrainConfig, name: &str, quickstart: &TrainConfig) {
    let t5 = recipe(&format!("configs/ablation/table5-{name}.toml"));
    assert_eq!((&r.model.fpe, &r.model.cost_crafter), (&t5.model.fpe, &t5.model.cost_crafter), "row {name}");
    assert_eq!(r.model.mdr.is_some(), t5.model.mdr.is_some(), "row {name}");
    if r.model.mdr.is_some() {
        assert_eq!(r.model.mdr, quickstart.model.mdr, "row {name}: the quickstart's K");
    }
    assert_eq!((r.loss.mutual_form, r.loss.lambda_ord), (t5.loss.mutual_form, t5.loss.lambda_ord), "row {name}");
}

#[test]
fn experiment_recipes_are_the_quickstart_with_exactly_their_rows_switches() {
    // Issue 13 §4 (configs/experiments): the quickstart's data, optimiser, seed and steps; the model and loss
    // switches of the Table V row; the variants of row H change only what their names say.
    let quickstart = recipe("configs/quickstart.toml");
    let qs = |name: &str| recipe(&format!("configs/experiments/qs-row-{name}.toml"));
    for name in ["A", "D", "H"] {
        let r = qs(name);
        assert_eq!((&r.data, &r.optim, r.run.seed), (&quickstart.data, &quickstart.optim, quickstart.run.seed));
        assert_eq!(r.run.name, format!("qs-row-{name}"));
        assert_rows_switches(&r, name, &quickstart);
        assert_eq!(r.model.mono_prior, quickstart.model.mono_prior, "row {name}");
    }
    let h = qs("H");
    let mut expect = quickstart.clone();
    expect.run.name = "qs-row-H".into();
    expect.model.fpe = recipe("configs/ablation/table5-H.toml").model.fpe;
    expect.loss.lambda_mono = 0.0;
    assert_eq!(h, expect, "row H is the quickstart but for the FPE's depth coordinate and the paper's losses");
    let mut expect = h.clone();
    expect.run.name = "qs-row-H-literal".into();
    expect.model.mono_prior = expect.model.mono_prior.clone().with_range(PriorRange::Depth);
    let cc = expect.model.cost_crafter.take().unwrap();
    let attention = cc.attention.clone().with_ordinal_bias(OrdinalBias::Product).with_broadcast(Broadcast::Literal);
    expect.model.cost_crafter =
        Some(cc.with_projection_activation(ProjectionActivation::None).with_attention(attention));
    assert_eq!(qs("H-literal"), expect);
    let mut expect = h.clone();
    expect.run.name = "qs-row-H-lambda-mono".into();
    expect.loss.lambda_mono = 0.1;
    assert_eq!(qs("H-lambda-mono"), expect);
}

#[test]
fn mini_table_v_rows_are_the_quickstart_at_128_with_exactly_their_rows_switches() {
    // Issue 28 §4: the quickstart's data (but size and root), optimiser and seed; the Table V row's model and loss
    // switches; the paper's FPE and losses.
    let quickstart = recipe("configs/quickstart.toml");
    for name in ["A", "D", "E", "H"] {
        let r = recipe(&format!("configs/experiments/mini-table5-{name}.toml"));
        let mut data = quickstart.data.clone();
        (data.root, data.height, data.width) = (PathBuf::from("datasets/synthetic-128"), 128, 128);
        assert_eq!((&r.data, &r.optim, r.run.seed), (&data, &quickstart.optim, quickstart.run.seed), "row {name}");
        assert_eq!(r.run.name, format!("mini-table5-{name}"));
        assert_rows_switches(&r, name, &quickstart);
        assert_eq!((r.loss.lambda_mono, r.model.fpe.as_ref().unwrap().depth), (0.0, FpeDepth::Frustum), "row {name}");
        assert_eq!(r.model.batch_norm, quickstart.model.batch_norm, "row {name}");
        assert_eq!(r.data.stress_families().len(), 14, "row {name}: every stress family");
    }
}

#[test]
fn mini_table_v_second_seeds_are_their_rows_but_for_the_seed_and_the_name() {
    // Issue 28 §4: two seeds; the second trains on the same scenes (data.synthetic.seed unchanged).
    for name in ["A", "D", "E", "H"] {
        let mut expect = recipe(&format!("configs/experiments/mini-table5-{name}.toml"));
        (expect.run.name, expect.run.seed) = (format!("mini-table5-{name}-seed1"), 1);
        assert_eq!(recipe(&format!("configs/experiments/mini-table5-{name}-seed1.toml")), expect, "row {name}");
    }
}

#[test]
fn bare_config_names_resolve_into_configs() {
    let root = repo();
    assert_eq!(
        resolve_config_in(&root, Path::new("configs/quickstart.toml")).unwrap(),
        PathBuf::from("configs/quickstart.toml")
    );
    assert_eq!(
        resolve_config_in(&root, Path::new("quickstart.toml")).unwrap(),
        PathBuf::from("configs/quickstart.toml")
    );
    assert_eq!(resolve_config_in(&root, Path::new("quickstart")).unwrap(), PathBuf::from("configs/quickstart.toml"));
    let missing = resolve_config_in(&root, Path::new("no-such-recipe.toml")).unwrap_err().to_string();
    assert!(missing.contains("configs/no-such-recipe.toml"), "{missing}");
}

fn recipe(path: &str) -> TrainConfig {
    let path = repo().join(path);
    let text = std::fs::read_to_string(&path).unwrap();
    let table = load_table(&text, "recipe", path.parent().unwrap(), 0).unwrap();
    TrainConfig::from_table(table, "recipe").unwrap()
}

#[test]
fn ablation_rows_add_exactly_the_table_v_components_to_the_prior_free_baseline() {
    let row = |r: &str| recipe(&format!("configs/ablation/table5-{r}.toml"));
    let a = row("A");
    assert!(!a.model.uses_the_prior(), "row A reads D_mono somewhere: {:?}", a.model);
    assert_eq!(a.model.fpe.as_ref().unwrap().depth, FpeDepth::Frustum);
    assert!(a.model.cost_crafter.is_none() && a.model.mdr.is_none() && a.loss.lambda_ord == 0.0);
    assert!(a.model.side_view_attention.is_some(), "side-view attention of the DINO tokens stays in the baseline");
    assert_eq!(a.optim.schedule.milestones, vec![4, 6, 8]);
    assert_eq!((a.data.views, a.data.height, a.run.name.as_str()), (5, 512, "table5-A"));
    // Each row = row A with exactly its Table V components: (MV, BM, MDR, L_mut form, λ_ord).
    let rows = [
        ("B", Some((true, false)), false, MutualForm::FinalIterate, 0.0),
        ("C", Some((false, true)), false, MutualForm::FinalIterate, 0.0),
        ("D", Some((true, true)), false, MutualForm::FinalIterate, 0.0),
        ("E", None, true, MutualForm::FinalIterate, 0.0),
        ("F", Some((true, true)), true, MutualForm::FinalIterate, 0.0),
        ("G", Some((true, true)), true, MutualForm::Decayed, 0.0),
        ("H", Some((true, true)), true, MutualForm::Decayed, 0.02),
    ];
    let dtu = recipe("configs/dtu.toml");
    for (name, cc, mdr, mutual_form, lambda_ord) in rows {
        let r = row(name);
        let mut expect = a.clone();
        expect.run.name = format!("table5-{name}");
        expect.model.cost_crafter =
            cc.map(|(mv, bm)| CostCrafterConfig::new().with_mono_volume(mv).with_bin_attention(bm));
        expect.model.mdr = mdr.then(|| dtu.model.mdr.clone().unwrap());
        expect.loss.mutual_form = mutual_form;
        expect.loss.lambda_ord = lambda_ord;
        assert_eq!(r, expect, "row {name}");
        assert!(r.model.uses_the_prior(), "row {name}");
    }
    // H is the full model: configs/dtu.toml in every [model] and [loss] key (and everything else but its name).
    let h = row("H");
    assert_eq!(h.model, dtu.model, "row H's [model] is configs/dtu.toml's");
    assert_eq!(h.loss, dtu.loss, "row H's [loss] is configs/dtu.toml's");
    let mut h = h;
    h.run.name = dtu.run.name.clone();
    assert_eq!(h, dtu);
    assert_eq!(dtu.model.fpe.as_ref().unwrap().depth, FpeDepth::Frustum);
    let k = recipe("configs/ablation/table7-k3333.toml");
    assert_eq!(k.model.mdr.as_ref().unwrap().iterations, [3, 3, 3, 3]);
    let b = recipe("configs/blendedmvs.toml");
    assert_eq!((b.data.views, b.data.height, b.data.width, b.optim.epochs, b.optim.batch_size), (11, 576, 768, 15, 2));
    assert_eq!(b.optim.schedule.milestones, vec![6, 8, 10, 12]);
    assert_eq!(b.model.mdr.as_ref().unwrap().iterations, [12, 8, 5, 3]);
}

#[test]
fn the_old_model_keys_load_as_they_did() {
    let parse = |model: &str| TrainConfig::from_toml_unchecked(&quickstart_model(model), "old.toml").unwrap().model;
    let halves = |m: &M2DepthConfig| m.cost_crafter.as_ref().map(|c| (c.mono_volume, c.bin_attention));
    assert_eq!(halves(&parse("cost_crafter = \"full\"")), Some((true, true)));
    assert_eq!(halves(&parse("cost_crafter = \"mono_volume\"")), Some((true, false)));
    assert_eq!(halves(&parse("cost_crafter = \"bin_attention\"")), Some((false, true)));
    assert_eq!(halves(&parse("cost_crafter = \"off\"")), None);
    let m = parse("mdr = true\nmdr_iterations = [4, 3, 2, 1]\nmdr_test_iterations = [5, 5, 5, 5]");
    let mdr = m.mdr.unwrap();
    assert_eq!((mdr.iterations, mdr.test_iterations), ([4, 3, 2, 1], Some([5; 4])));
    assert!(parse("mdr = false\nmdr_iterations = [4, 3, 2, 1]").mdr.is_none(), "K of a switched-off MDR");
    assert!(parse("side_view_attention = false\nmono_prior = \"precomputed\"").dfm.is_none(), "nothing reads the DFM");
    assert_eq!(parse("mono_prior = \"precomputed\"").mono_prior.source, PriorSource::Precomputed);
    let m = parse("mono_prior = \"dfm\"\ndfm_weights = \"weights/dav2.pth\"");
    assert_eq!(m.mono_prior.source, PriorSource::Dfm);
    assert_eq!(m.dfm.unwrap().weights, Some(PathBuf::from("weights/dav2.pth")));
    // The quickstart, as the old `[model]` mapped it: the model's defaults with K = 2 and the precomputed prior;
    // since issue 18 also batch statistics at test time and stage 2's wider window; since issue 31 D_mono in the
    // FPE said out loud (the default became the frustum's depths); since issue 28 MDR's prior-guided hand-over.
    let expect = M2DepthConfig::new()
        .with_fpe(Some(::model::features::FpeConfig::new().with_depth(FpeDepth::Mono)))
        .with_mdr(Some(MdrConfig::new().with_iterations([2; 4]).with_mono_upsampling(MonoUpsampling::PriorGuided)))
        .with_mono_prior(::model::dfm::MonoPriorConfig::new().with_source(PriorSource::Precomputed))
        .with_batch_norm(::model::layers::BatchNormStatistics::Batch)
        .with_cascade(::model::config::CascadeConfig::new().with_interval_ratio([2.0, 0.5, 0.5]));
    assert_eq!(TrainConfig::quickstart().model, expect);
}

/// The quickstart recipe with `model` as its whole `[model]` section.
fn quickstart_model(model: &str) -> String {
    let mut t: toml::Table = toml::from_str(QUICKSTART_TOML).unwrap();
    t.insert("model".into(), toml::Value::Table(toml::from_str(model).unwrap()));
    toml::to_string(&t).unwrap()
}

/// Every switch away from its default (and the optional parts in both states).
pub(crate) fn every_switch_flipped() -> TrainConfig {
    let mut c = TrainConfig::quickstart();
    c.model.fpe = Some(FpeConfig::new().with_placement(FpePlacement::CostVolume).with_depth(FpeDepth::Hypotheses));
    c.model.side_view_attention =
        Some(SideViewAttentionConfig::new().with_token_dim(48).with_heads(4).with_attention(AttentionKind::Softmax));
    c.model.dfm = Some(DepthAnythingConfig::small(48, 4, 16, [8, 8, 16, 16]));
    let cascade = &mut c.model.cascade;
    cascade.readout = ::model::cost_volume::DepthReadout::Expectation;
    cascade.range_schedule = ::model::cost_volume::RangeSchedule::Spacing;
    cascade.final_confidence = ::model::config::FinalConfidence::ProbabilityMaxMean;
    cascade.interval_ratio = [0.25, 0.5, 0.75];
    c.model.mono_prior = c.model.mono_prior.clone().with_range(PriorRange::Depth).with_mad_k(2.5);
    c.model.cost_crafter = Some(
        CostCrafterConfig::new()
            .with_multi_view_volume(MultiViewVolume::Raw)
            .with_stage1_regularizer(true)
            .with_projection_activation(ProjectionActivation::None)
            .with_bin_spacing(BinSpacing::InverseDepth)
            .with_attention(
                BinAttentionConfig::new()
                    .with_ordinal_bias(OrdinalBias::Product)
                    .with_broadcast(Broadcast::Literal)
                    .with_mu_init(0.3)
                    .with_shared_projections(false),
            ),
    );
    c.model.mdr = Some(
        MdrConfig::new()
            .with_iterations([3, 2, 2, 2])
            .with_test_iterations(Some([4, 3, 2, 2]))
            .with_mono_init(MonoInit::Identity)
            .with_refine_with_updated_mono(false)
            .with_normalise_depth(false)
            .with_detach_iterates(false),
    );
    c.loss.lambda_mono = 0.1;
    c
}

#[test]
fn every_switch_round_trips_through_the_recipe_toml() {
    let flipped = every_switch_flipped();
    let text = flipped.to_toml();
    assert_eq!(TrainConfig::from_toml(&text, "config.toml").unwrap(), flipped);
    // The parts off: `false` in TOML, off again when read back.
    let mut off = TrainConfig::quickstart();
    (off.model.fpe, off.model.cost_crafter, off.model.mdr) = (None, None, None);
    let text = off.to_toml();
    assert!(text.contains("fpe = false") && text.contains("mdr = false"), "{text}");
    assert_eq!(TrainConfig::from_toml(&text, "config.toml").unwrap(), off);
}

#[test]
fn reference_toml_lists_every_field_and_equals_the_defaults() {
    let reference = recipe("configs/reference.toml");
    assert_eq!(reference.model, M2DepthConfig::new());
    assert_eq!(reference.loss, LossConfig::default());
    // Every field of the defaults is written out (not merely inherited): compare the keys of the file's own
    // [model] and [loss] with those of the serialised defaults; a `None` default is a commented-out line.
    let text = std::fs::read_to_string(repo().join("configs/reference.toml")).unwrap();
    let own: toml::Table = toml::from_str(&text).unwrap();
    fn keys(prefix: &str, t: &toml::Table, out: &mut Vec<String>) {
        for (k, v) in t {
            let path = format!("{prefix}.{k}");
            if let toml::Value::Table(inner) = v {
                keys(&path, inner, out);
            } else {
                out.push(path);
            }
        }
    }
    let (mut want, mut have) = (Vec::new(), Vec::new());
    for (section, defaults) in [
        ("model", toml::Table::try_from(M2DepthConfig::new()).unwrap()),
        ("loss", toml::Table::try_from(LossConfig::default()).unwrap()),
    ] {
        keys(section, &defaults, &mut want);
        keys(section, own[section].as_table().unwrap(), &mut have);
    }
    want.sort();
    have.sort();
    assert_eq!(have, want);
    for commented in ["# test_iterations = ", "# weights = "] {
        assert!(text.contains(commented), "{commented}");
    }
}

#[test]
fn unknown_model_keys_are_rejected_with_their_name() {
    for (model, name) in [
        ("readout = \"argmax\"", "readout"),
        ("[cascade]\nreaduot = \"argmax\"", "readuot"),
        ("[cost_crafter]\nprojection_activaton = \"none\"", "projection_activaton"),
        ("[cost_crafter.attention]\nordinal = \"product\"", "ordinal"),
        ("[mdr]\ndetach = false", "detach"),
        ("[mono_prior]\nrange_mapping = \"depth\"", "range_mapping"),
    ] {
        match TrainConfig::from_toml(&quickstart_model(model), "test.toml").unwrap_err() {
            TrainerError::ConfigSyntax { source, .. } => {
                let message = source.to_string();
                assert!(message.contains(&format!("unknown field `{name}`")), "{model}: {message}");
            }
            other => panic!("{model}: {other}"),
        }
    }
    // A misspelt value is refused naming the accepted ones.
    let err = TrainConfig::from_toml(&quickstart_model("[cost_crafter]\nprojection_activation = \"tanh\""), "t")
        .unwrap_err()
        .to_string();
    assert!(err.contains("tanh") && err.contains("relu"), "{err}");
}

#[test]
fn invalid_networks_name_the_model_field() {
    for (model, field) in [
        ("[cascade]\ngroups = [8, 8, 4, 3]", "model.cascade.groups"),
        ("[mdr]\niterations = [2, 0, 2, 2]", "model.mdr.iterations"),
        ("[fpe]\nplacement = \"cost_volume\"", "model.fpe.depth"),
        ("[cost_crafter]\nstage1_regularizer = false", "model.cost_crafter.stage1_regularizer"),
        ("dfm = false", "model.dfm"),
    ] {
        let (got, message) = field_error(&quickstart_model(model));
        assert_eq!(got, field, "{model}: {message}");
    }
}

#[test]
fn k_of_one_at_a_stage_is_warned_about() {
    assert!(TrainConfig::quickstart().warnings().is_empty());
    let one = TrainConfig::from_toml(&quickstart_model("[mdr]\niterations = [2, 1, 2, 1]"), "t").unwrap();
    let warnings = one.warnings();
    assert_eq!(warnings.len(), 1, "{warnings:?}");
    assert!(warnings[0].contains("stage 2, 4") && warnings[0].contains("C_0"), "{warnings:?}");
    assert_eq!(recipe("configs/ablation/table7-k1111.toml").warnings().len(), 1);
    assert!(recipe("configs/ablation/table5-A.toml").warnings().is_empty(), "no MDR, no warning");
}

#[test]
fn round_trips_through_toml() {
    let c = TrainConfig::quickstart();
    assert_eq!(TrainConfig::from_toml(&c.to_toml(), "rt").unwrap(), c);
}

/// Every leaf of a recipe as (dotted key, value).
fn leaves(config: &TrainConfig) -> std::collections::BTreeMap<String, toml::Value> {
    fn walk(prefix: &str, t: &toml::Table, out: &mut std::collections::BTreeMap<String, toml::Value>) {
        for (k, v) in t {
            let path = if prefix.is_empty() { k.clone() } else { format!("{prefix}.{k}") };
            match v {
                toml::Value::Table(inner) => walk(&path, inner, out),
                other => {
                    out.insert(path, other.clone());
                }
            }
        }
    }
    let mut out = std::collections::BTreeMap::new();
    walk("", &toml::Table::try_from(config).unwrap(), &mut out);
    out
}

#[test]
fn the_paper_literal_recipe_is_the_dtu_recipe_with_exactly_the_literal_forms() {
    // configs/experiments/dtu-literal.toml: configs/dtu.toml with the raw Cost-Crafter input (§III-A/B), linear
    // projections and the product ordinal bias and literal broadcast (§III-A), the prior linear in depth (App. A-2).
    let dtu = recipe("configs/dtu.toml");
    let literal = recipe("configs/experiments/dtu-literal.toml");
    literal.model.validate().unwrap();
    let (a, b) = (leaves(&dtu), leaves(&literal));
    assert_eq!(a.keys().collect::<Vec<_>>(), b.keys().collect::<Vec<_>>(), "the same keys");
    let differ: Vec<(&str, &str)> = a
        .iter()
        .filter(|(k, v)| b[*k] != **v)
        .map(|(k, _)| (k.as_str(), b[k].as_str().unwrap_or("(not a string)")))
        .collect();
    assert_eq!(
        differ,
        [
            ("model.cost_crafter.attention.broadcast", "literal"),
            ("model.cost_crafter.attention.ordinal_bias", "product"),
            ("model.cost_crafter.multi_view_volume", "raw"),
            ("model.cost_crafter.projection_activation", "none"),
            ("model.mono_prior.range", "depth"),
            ("run.name", "dtu-literal"),
        ]
    );
    let mut expect = dtu.clone();
    expect.run.name = "dtu-literal".into();
    expect.model.mono_prior = expect.model.mono_prior.clone().with_range(PriorRange::Depth);
    let cc = expect.model.cost_crafter.take().unwrap();
    let attention = cc.attention.clone().with_ordinal_bias(OrdinalBias::Product).with_broadcast(Broadcast::Literal);
    expect.model.cost_crafter = Some(
        cc.with_multi_view_volume(MultiViewVolume::Raw)
            .with_projection_activation(ProjectionActivation::None)
            .with_attention(attention),
    );
    assert_eq!(literal, expect);
    assert!(literal.model.cost_crafter.as_ref().unwrap().stage1_regularizer, "the stage-1 trunk stays");
}

#[test]
fn the_paper_literal_network_trains_a_step_on_synthetic_scenes() {
    // The literal recipe's whole [model] (every literal form at once, K = [12, 8, 5, 3], D_mono from the DFM
    // through the linear-in-depth mapping; the DFM random, the official weights not being in the repository) on
    // tiny synthetic scenes: one optimizer step and the validation after it.
    let root = std::env::temp_dir().join(format!("m2depth-literal-step-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&root);
    let literal = recipe("configs/experiments/dtu-literal.toml");
    let mut config = TrainConfig::quickstart();
    config.model = literal.model;
    config.model.dfm.as_mut().unwrap().weights = None;
    assert_eq!(config.model.mono_prior.source, PriorSource::Dfm);
    config.run.name = "dtu-literal".into();
    config.run.out_dir = root.join("runs");
    config.data.root = root.join("scenes");
    let synthetic = &mut config.data.synthetic;
    (synthetic.train_scenes, synthetic.views_per_scene, synthetic.supersampling) = (1, 3, 1);
    synthetic.transfer_scenes = 0;
    config.optim.max_steps = Some(1);
    config.optim.schedule.warmup_steps = 0;
    config.validation.at_start = false;
    config.validation.samples = 1;
    config.logging.image_every = 0;
    config.logging.progress = ProgressMode::Plain;
    config.validate().unwrap();
    let summary =
        crate::run::setup::train(crate::run::setup::RunStart::New(Box::new(config)), &Default::default()).unwrap();
    assert_eq!((summary.steps, summary.skipped_batches), (1, 0));
    let absrel = summary.final_val.as_ref().map(|v| v.final_stage.absrel);
    assert!(absrel.is_some_and(f64::is_finite), "{absrel:?}");
    assert!(summary.checkpoint.join("model.bpk").is_file());
    let _ = std::fs::remove_dir_all(&root);
}
