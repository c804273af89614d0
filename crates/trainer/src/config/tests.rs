//! Configs parse, every shipped recipe validates, and wrong values fail with the field's name.

use super::*;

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
    assert!(c.model.mdr);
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
    let dirs = [repo().join("configs"), repo().join("configs/ablation")];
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
    assert!(seen >= 3 + 8 + 5, "{seen} recipes");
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

#[test]
fn ablation_rows_inherit_the_dtu_recipe() {
    let row = |name: &str| {
        let text = std::fs::read_to_string(repo().join("configs/ablation").join(name)).unwrap();
        let table = load_table(&text, name, &repo().join("configs/ablation"), 0).unwrap();
        toml::Value::Table(table).try_into::<TrainConfig>().unwrap()
    };
    let a = row("table5-A.toml");
    assert_eq!((a.model.cost_crafter, a.model.mdr, a.loss.lambda_ord), (CostCrafterMode::Off, false, 0.0));
    assert_eq!(a.optim.schedule.milestones, vec![4, 6, 8]);
    assert_eq!((a.data.views, a.data.height, a.run.name.as_str()), (5, 512, "table5-A"));
    let e = row("table5-E.toml");
    assert_eq!(e.loss.mutual_form, MutualForm::FinalIterate);
    let h = row("table5-H.toml");
    let text = std::fs::read_to_string(repo().join("configs/dtu.toml")).unwrap();
    let dtu = toml::Value::Table(load_table(&text, "dtu", &repo().join("configs"), 0).unwrap())
        .try_into::<TrainConfig>()
        .unwrap();
    assert_eq!(TrainConfig { run: dtu.run.clone(), ..h.clone() }, dtu);
    let k = row("table7-k3333.toml");
    assert_eq!(k.model.mdr_iterations, [3, 3, 3, 3]);
    let text = std::fs::read_to_string(repo().join("configs/blendedmvs.toml")).unwrap();
    let b = toml::Value::Table(load_table(&text, "b", &repo().join("configs"), 0).unwrap())
        .try_into::<TrainConfig>()
        .unwrap();
    assert_eq!((b.data.views, b.data.height, b.data.width, b.optim.epochs, b.optim.batch_size), (11, 576, 768, 15, 2));
    assert_eq!(b.optim.schedule.milestones, vec![6, 8, 10, 12]);
    assert_eq!(b.model.mdr_iterations, [12, 8, 5, 3]);
}

#[test]
fn round_trips_through_toml() {
    let c = TrainConfig::quickstart();
    assert_eq!(TrainConfig::from_toml(&c.to_toml(), "rt").unwrap(), c);
}
