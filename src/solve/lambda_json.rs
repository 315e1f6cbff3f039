//! Reading a [`LambdaChoice`] back from the JSON its `Serialize` writes (`--lambda-curve`,
//! the provenance sidecar's `lambda.choice`), with the bounds a damaged file is refused by.

use super::{Curve, CurvePoint, Lambda, LambdaChoice};
use crate::limits::{MAX_CURVE_POINTS, MAX_CURVE_VALUE};

fn json_f64(v: &serde_json::Value) -> f64 {
    // serde_json writes NaN (a weight without samples) as null.
    v.as_f64().unwrap_or(f64::NAN)
}

impl LambdaChoice {
    /// A [`LambdaChoice`] from its JSON (as `--lambda-curve` and the provenance sidecar's
    /// `lambda.choice` write it); values outside `0..=MAX_CURVE_VALUE` are an error. The
    /// reader of what [`Serialize`] writes, so the two live together.
    pub(crate) fn from_json(v: &serde_json::Value) -> Result<LambdaChoice, String> {
        let lambda = v["lambda"]
            .as_array()
            .filter(|a| a.len() == 2)
            .ok_or("`lambda` is not [LY, LC]")?;
        let curves = v["curves"]
            .as_array()
            .ok_or("`curves` is not a list")?
            .iter()
            .map(|c| {
                Ok(Curve {
                    weight: c["weight"]
                        .as_str()
                        .ok_or("a curve has no `weight`")?
                        .into(),
                    points: c["points"]
                        .as_array()
                        .ok_or("a curve has no `points`")?
                        .iter()
                        .map(|p| CurvePoint {
                            lambda: json_f64(&p["lambda"]),
                            error: json_f64(&p["error"]),
                        })
                        .collect(),
                    chosen: json_f64(&c["chosen"]),
                    error: json_f64(&c["error"]),
                    bound: json_f64(&c["bound"]),
                })
            })
            .collect::<Result<Vec<_>, String>>()?;
        // Values a reconstruction can write: a lambda or an error far outside them is a
        // damaged file (and would make a log axis span hundreds of decades).
        let plausible =
            |x: f64| x.is_nan() || (x.is_finite() && (0.0..=MAX_CURVE_VALUE).contains(&x));
        for c in &curves {
            for (what, x) in c
                .points
                .iter()
                .flat_map(|p| [("a point's lambda", p.lambda), ("a point's error", p.error)])
                .chain([
                    ("`chosen`", c.chosen),
                    ("`error`", c.error),
                    ("`bound`", c.bound),
                ])
            {
                if !plausible(x) {
                    return Err(format!(
                        "curve '{}': {what} is {x:e}, outside 0..={MAX_CURVE_VALUE:e}",
                        c.weight
                    ));
                }
            }
        }
        if curves.iter().map(|c| c.points.len()).sum::<usize>() > MAX_CURVE_POINTS {
            return Err(format!("more than {MAX_CURVE_POINTS} curve points"));
        }
        // Files from before the tolerance was written name their rule only.
        let standard_errors = match v["standard_errors"].as_f64() {
            Some(k) if k.is_finite() && (0.0..=MAX_CURVE_VALUE).contains(&k) => k,
            Some(k) => return Err(format!("`standard_errors` is {k:e}, not a tolerance")),
            None if v["rule"].as_str() == Some("minimum") => 0.0,
            None => 1.0,
        };
        Ok(LambdaChoice {
            lambda: Lambda {
                luminance: json_f64(&lambda[0]),
                color: json_f64(&lambda[1]),
            },
            curves,
            folds: v["folds"].as_u64().unwrap_or(0) as usize,
            texels: v["texels"].as_u64().unwrap_or(0) as usize,
            seed: v["seed"].as_u64().unwrap_or(0),
            rule: super::lambda::rule_name(standard_errors),
            standard_errors,
        })
    }
}
