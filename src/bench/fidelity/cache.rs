//! The synthesized classes, cached under the work folder keyed by their parameters, so a
//! second run only reconstructs.

use super::*;

/// A synthesized class in the cache: each material's BTF and its exact model.
pub(super) struct CachedClass {
    pub(super) names: Vec<String>,
    pub(super) btfs: Vec<FactorizedBtf>,
    pub(super) materials: Vec<Material>,
}

/// Loads a class from the cache, or synthesizes it there (written under a temporary name
/// and renamed, so an interrupted run leaves no half class).
pub(super) fn class_of(
    config: &FidelityConfig,
    class: Class,
    work: &Path,
    progress: &mut dyn FnMut(&str, usize, usize),
) -> Result<CachedClass, FidelityError> {
    let dir = work.join(config.class_key(class));
    let set = DirectionSet::ubo2014();
    let names: Vec<String> = (0..config.materials)
        .map(|i| format!("{}-{:02}", class.name(), i + 1))
        .collect();
    let specs: Vec<MaterialSpec> = (0..config.materials)
        .map(|i| {
            MaterialSpec::draw(
                class,
                config.size,
                config.size,
                config.seed * 1000 + i as u64,
            )
        })
        .collect();
    if !dir.is_dir() {
        let partial = crate::output::PartialDir::create(&dir).map_err(stage("cache"))?;
        let params = CompressParams {
            components: config.components,
            scalar: Scalar::F32,
            ..CompressParams::default()
        };
        let rows = set.len() * set.len();
        let n = config.materials;
        for (i, spec) in specs.iter().enumerate() {
            let m = Material::new(spec.clone());
            let btf = synthesize(&m, &set, &set, &params, &mut |d| {
                progress(class.name(), i * rows + d, n * rows)
            })
            .map_err(stage("synth"))?;
            btf.write(&partial.path().join(format!("{}.btf", names[i])))
                .map_err(stage("synth"))?;
        }
        partial.commit().map_err(stage("cache"))?;
    }
    // The exact models beside the BTFs, so any case can be looked at again with the
    // command-line tools (`capture --material`, `eval --reference`).
    for (name, spec) in names.iter().zip(&specs) {
        let path = dir.join(format!("{name}.json"));
        if !path.exists() {
            crate::output::write_json(&path, spec).map_err(stage("cache"))?;
        }
    }
    let btfs = names
        .iter()
        .map(|n| FactorizedBtf::read(&dir.join(format!("{n}.btf"))))
        .collect::<Result<Vec<_>, _>>()
        .map_err(stage("cache"))?;
    Ok(CachedClass {
        names,
        btfs,
        materials: specs.into_iter().map(Material::new).collect(),
    })
}

/// What every run needs: the direction set, the scored pairs, the checked work folder and
/// a scratch folder `scratch` inside it for captures and fits, never committed (removed
/// at the end, on error and on Ctrl-C: it is registered like every partial output).
pub(super) fn setup(
    config: &FidelityConfig,
    work: &Path,
    scratch: &str,
) -> Result<(DirectionSet, Pairs, crate::output::PartialDir), FidelityError> {
    let pairs = Pairs::Random {
        count: config.pairs,
        seed: config.seed,
    };
    crate::output::work_folder(work).map_err(stage("work folder"))?;
    let scratch =
        crate::output::PartialDir::create(&work.join(scratch)).map_err(stage("scratch"))?;
    Ok((DirectionSet::ubo2014(), pairs, scratch))
}
