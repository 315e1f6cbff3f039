//! The command line's value parsers: lambda settings and pairs, sizes, ranks, angles,
//! exposures and the other flag values clap hands over as text, each with the message a
//! user sees for a bad value.

use btfgpu::directions::Direction;
use btfgpu::limits::MAX_LAMBDA;
use btfgpu::solve::{AutoLambda, Lambda, LambdaSetting};

use super::PairsArg;

pub(super) fn parse_lambda_setting(s: &str) -> Result<LambdaSetting, String> {
    if let Some(a) = AutoLambda::from_name(s) {
        return Ok(LambdaSetting::Auto(a));
    }
    parse_lambda(s).map(LambdaSetting::Given)
}

pub(super) fn parse_anchor(s: &str) -> Result<f64, String> {
    let k: f64 = s
        .parse()
        .map_err(|_| format!("'{s}' is not a number (the anchors' weight, in [0, 1))"))?;
    if !(0.0..1.0).contains(&k) {
        return Err(format!("the anchors' weight must lie in [0, 1), got {s}"));
    }
    Ok(k)
}

pub(super) fn parse_share(s: &str) -> Result<f64, String> {
    let k: f64 = s
        .parse()
        .map_err(|_| format!("'{s}' is not a number (the free normals' share, in [0, 1])"))?;
    if !(0.0..=1.0).contains(&k) {
        return Err(format!(
            "the free normals' share must lie in [0, 1], got {s}"
        ));
    }
    Ok(k)
}

pub(super) fn parse_prior(s: &str) -> Result<btfgpu::solve::Prior, String> {
    btfgpu::solve::Prior::from_name(s).ok_or_else(|| {
        let names: Vec<&str> = btfgpu::solve::Prior::ALL.iter().map(|p| p.name()).collect();
        format!("unknown prior '{s}' (one of: {})", names.join(", "))
    })
}

/// `--prior`: a prior, or `auto` (`None`: the basis decides).
#[derive(Clone, Copy, Debug)]
pub struct PriorArg(pub Option<btfgpu::solve::Prior>);

/// `--prior`: a prior's name, or `auto`.
pub(super) fn parse_prior_arg(s: &str) -> Result<PriorArg, String> {
    if s == "auto" {
        return Ok(PriorArg(None));
    }
    parse_prior(s)
        .map(|p| PriorArg(Some(p)))
        .map_err(|e| e.replace(" (one of: ", " (auto or one of: "))
}

pub(super) fn parse_weighting(s: &str) -> Result<btfgpu::solve::Weighting, String> {
    btfgpu::solve::Weighting::from_name(s)
        .ok_or_else(|| format!("{s:?} is not one of uniform, luminance, luminance2"))
}

pub(super) fn parse_size(s: &str) -> Result<(usize, usize), String> {
    let (w, h) = s
        .split_once(['x', 'X'])
        .ok_or_else(|| format!("expected WxH, got {s:?}"))?;
    let p = |x: &str| match x.trim().parse::<usize>() {
        Ok(v) if v > 0 && v <= 1 << 14 => Ok(v),
        _ => Err(format!("size {x:?} is not an integer in 1..=16384")),
    };
    Ok((p(w)?, p(h)?))
}

pub(super) fn parse_error_scale(s: &str) -> Result<f32, String> {
    match s.trim().parse::<f32>() {
        Ok(v) if v.is_finite() && v > 0.0 => Ok(v),
        _ => Err(format!(
            "the error scale must be a positive finite number, got {s:?}"
        )),
    }
}

pub(super) fn parse_pair(s: &str) -> Result<(Direction, Direction), String> {
    let parts: Vec<&str> = s.split(',').map(str::trim).collect();
    let [vt, vp, lt, lp] = parts[..] else {
        return Err(format!("expected VT,VP,LT,LP in degrees, got {s:?}"));
    };
    Ok((
        parse_angles(&format!("{vt},{vp}"))?,
        parse_angles(&format!("{lt},{lp}"))?,
    ))
}

pub(super) fn parse_pairs(s: &str) -> Result<PairsArg, String> {
    if s.trim().eq_ignore_ascii_case("all") {
        return Ok(PairsArg::All);
    }
    match s.trim().parse::<usize>() {
        Ok(n) if n > 0 => Ok(PairsArg::Count(n)),
        _ => Err(format!("expected `all` or a positive count, got {s:?}")),
    }
}

pub(super) fn parse_lambda(s: &str) -> Result<Lambda, String> {
    let num = |x: &str| -> Result<f64, String> {
        let v: f64 = x
            .trim()
            .parse()
            .map_err(|_| format!("lambda {x:?} is not a number"))?;
        if !v.is_finite() || v < 0.0 {
            return Err(format!("lambda must be finite and >= 0, got {x}"));
        }
        if v > MAX_LAMBDA {
            return Err(format!(
                "lambda {x} is too large (at most {MAX_LAMBDA:e}: its square must stay finite)"
            ));
        }
        Ok(v)
    };
    let parts: Vec<&str> = s.split(',').collect();
    match parts[..] {
        [l] => {
            let l = num(l)?;
            Ok(Lambda {
                luminance: l,
                color: l,
            })
        }
        [ly, lc] => Ok(Lambda {
            luminance: num(ly)?,
            color: num(lc)?,
        }),
        _ => Err(format!("expected LY,LC, got {s:?}")),
    }
}

pub(super) fn parse_ranks(s: &str) -> Result<btfgpu::basis::Ranks, String> {
    let parse = |x: &str| -> Result<usize, String> {
        match x.trim().parse::<usize>() {
            Ok(0) | Err(_) => Err(format!("rank {x:?} is not a positive integer")),
            Ok(k) => Ok(k),
        }
    };
    let parts: Vec<&str> = s.split(',').collect();
    match parts[..] {
        [k] => Ok(btfgpu::basis::Ranks([parse(k)?; 3])),
        [ky, kc] => {
            let kc = parse(kc)?;
            Ok(btfgpu::basis::Ranks([parse(ky)?, kc, kc]))
        }
        _ => Err(format!("expected K or KY,KC, got {s:?}")),
    }
}

pub(super) fn parse_sheet(s: &str) -> Result<(usize, usize), String> {
    let (a, b) = s
        .split_once(['x', 'X'])
        .ok_or_else(|| format!("sheet {s:?} is not VIEWSxLIGHTS (e.g. 4x6)"))?;
    let n = |x: &str| match x.trim().parse::<usize>() {
        Ok(v) if (1..=64).contains(&v) => Ok(v),
        _ => Err(format!("sheet {s:?}: {x:?} is not a count in 1..=64")),
    };
    Ok((n(a)?, n(b)?))
}

pub(super) fn parse_exposure(s: &str) -> Result<f32, String> {
    match s.trim().parse::<f32>() {
        Ok(v) if v.is_finite() && v > 0.0 => Ok(v),
        _ => Err(format!(
            "exposure must be a positive finite number, got {s:?}"
        )),
    }
}

pub(super) fn parse_angles(s: &str) -> Result<Direction, String> {
    let parts: Vec<&str> = s.split(',').map(str::trim).collect();
    let [t, p] = parts[..] else {
        return Err(format!("expected THETA,PHI in degrees, got {s:?}"));
    };
    let t: f64 = t
        .parse()
        .map_err(|_| format!("theta {t:?} is not a number"))?;
    let p: f64 = p
        .parse()
        .map_err(|_| format!("phi {p:?} is not a number"))?;
    if !(0.0..=90.0).contains(&t) || !p.is_finite() {
        return Err(format!(
            "direction ({t}, {p}) is not in the upper hemisphere (theta 0..=90)"
        ));
    }
    Ok(Direction::from_degrees(t, p))
}
