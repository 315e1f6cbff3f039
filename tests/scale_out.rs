//! The scale-out files in `docs/scale-out/` run exactly the commands they name: the Slurm
//! array scripts and the Kubernetes Indexed Job's container script are run here, one
//! process per task with the environment the scheduler would give, then their merge step;
//! the merged `.btf` is bitwise the one-run reconstruction, and the merged partial bases
//! are the one-run basis.

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

use common::*;

fn docs(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("docs/scale-out")
        .join(name)
}

/// The shell script between the `nth` pair of `btfgpu-command` markers of a manifest,
/// unindented.
fn container_script(yaml: &Path) -> String {
    container_script_n(yaml, 0)
}

fn container_script_n(yaml: &Path, nth: usize) -> String {
    let text = std::fs::read_to_string(yaml).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    let at = |marker: &str| -> usize {
        lines
            .iter()
            .enumerate()
            .filter(|(_, l)| l.trim() == marker)
            .nth(nth)
            .expect("marker")
            .0
    };
    let (begin, end) = (at("# btfgpu-command-begin"), at("# btfgpu-command-end"));
    let indent = lines[begin].len() - lines[begin].trim_start().len();
    lines[begin + 1..end]
        .iter()
        .map(|l| l.get(indent..).unwrap_or("").to_string())
        .collect::<Vec<_>>()
        .join("\n")
}

fn run(cmd: &mut Command, what: &str) {
    let o = cmd.output().unwrap();
    assert!(
        o.status.success(),
        "{what}: {}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
}

#[test]
fn slurm_and_kubernetes_tiles_merge_into_the_one_run_file() {
    let dir = scratch("scale-out");
    let class = dir.join("class");
    btfgpu_ok(&[
        "synth",
        "--class",
        "leather",
        "--count",
        "2",
        "--size",
        "8x6",
        "--directions",
        "ubo2014",
        "--components",
        "8",
        "--seed",
        "3",
        "--out",
        s(&class),
    ]);
    let basis = dir.join("class.basis");
    btfgpu_ok(&[
        "basis",
        "--out",
        s(&basis),
        s(&class.join("leather-01.btf")),
        s(&class.join("leather-02.btf")),
        "--rank",
        "12,8",
    ]);
    // The basis by Slurm: one partial per material, then the merge.
    let list = dir.join("materials.txt");
    std::fs::write(
        &list,
        format!(
            "{}\n{}\n",
            class.join("leather-01.btf").display(),
            class.join("leather-02.btf").display()
        ),
    )
    .unwrap();
    let merged_basis = dir.join("merged.basis");
    let basis_env = |c: &mut Command| {
        c.env("MATERIALS", &list)
            .env("PARTS", dir.join("parts"))
            .env("BASIS", &merged_basis)
            .env("RANK", "12,8")
            .env("BTFGPU", env!("CARGO_BIN_EXE_btfgpu"));
    };
    for i in 0..2 {
        let mut c = Command::new("bash");
        c.arg(docs("slurm-basis.sh"))
            .env("SLURM_ARRAY_TASK_ID", i.to_string());
        basis_env(&mut c);
        run(&mut c, &format!("slurm basis task {i}"));
    }
    let mut c = Command::new("bash");
    c.arg(docs("slurm-basis-merge.sh"));
    basis_env(&mut c);
    run(&mut c, "slurm basis merge");
    assert_eq!(
        btfgpu::basis::Basis::load(&basis).unwrap(),
        btfgpu::basis::Basis::load(&merged_basis).unwrap(),
        "merged partial bases differ from one run"
    );
    // The basis by Kubernetes: the partial Job's script per index, then the merge Job's.
    let k8s_basis = dir.join("k8s.basis");
    let yaml = docs("k8s-basis-job.yaml");
    let (partial, merge) = (container_script_n(&yaml, 0), container_script_n(&yaml, 1));
    let k8s_env = |c: &mut Command| {
        c.env("MATERIALS", &list)
            .env("PARTS", dir.join("k8s-parts"))
            .env("BASIS", &k8s_basis)
            .env("RANK", "12,8")
            .env("BTFGPU", env!("CARGO_BIN_EXE_btfgpu"));
    };
    for i in 0..2 {
        let mut c = Command::new("sh");
        c.arg("-c")
            .arg(&partial)
            .env("JOB_COMPLETION_INDEX", i.to_string());
        k8s_env(&mut c);
        run(&mut c, &format!("k8s basis index {i}"));
    }
    let mut c = Command::new("sh");
    c.arg("-c").arg(&merge);
    k8s_env(&mut c);
    run(&mut c, "k8s basis merge");
    assert_eq!(
        btfgpu::basis::Basis::load(&basis).unwrap(),
        btfgpu::basis::Basis::load(&k8s_basis).unwrap(),
        "Kubernetes partial bases merged differ from one run"
    );
    let capture = dir.join("capture");
    btfgpu_ok(&[
        "capture",
        "--material",
        s(&class.join("leather-02.json")),
        "--device",
        "tac7-30",
        "--out",
        s(&capture),
        "--noise",
        "shot",
    ]);
    let one = dir.join("one.btf");
    btfgpu_ok(&[
        "reconstruct",
        "--basis",
        s(&basis),
        "--capture",
        s(&capture),
        "--out",
        s(&one),
        "--backend",
        "cpu",
    ]);
    let tiles = 3;
    // The tiles pin the one run's backend (through the scripts' BACKEND), so the test
    // holds on a machine with a GPU too.
    let env = |c: &mut Command, out: &Path| {
        c.env("BACKEND", "cpu")
            .env("BASIS", &basis)
            .env("CAPTURE", &capture)
            .env("OUT", out)
            .env("TILES", tiles.to_string())
            .env("BTFGPU", env!("CARGO_BIN_EXE_btfgpu"));
    };
    // Slurm: one process per array task, then the merge job.
    let slurm_out = dir.join("slurm.btf");
    for i in 0..tiles {
        let mut c = Command::new("bash");
        c.arg(docs("slurm-reconstruct.sh"))
            .env("SLURM_ARRAY_TASK_ID", i.to_string());
        env(&mut c, &slurm_out);
        run(&mut c, &format!("slurm task {i}"));
    }
    let mut c = Command::new("bash");
    c.arg(docs("slurm-merge.sh"));
    env(&mut c, &slurm_out);
    run(&mut c, "slurm merge");
    assert_eq!(
        std::fs::read(&one).unwrap(),
        std::fs::read(&slurm_out).unwrap(),
        "Slurm tiles merged differ from one run"
    );
    // Kubernetes: the Indexed Job's container script per completion index, then the merge
    // Job's.
    let k8s_out = dir.join("k8s/out/scan.btf");
    let job = container_script(&docs("k8s-reconstruct-job.yaml"));
    assert!(
        job.contains("reconstruct") && job.contains("--tile"),
        "{job}"
    );
    for i in 0..tiles {
        let mut c = Command::new("sh");
        c.arg("-c")
            .arg(&job)
            .env("JOB_COMPLETION_INDEX", i.to_string())
            .env("LAMBDA", "auto");
        env(&mut c, &k8s_out);
        run(&mut c, &format!("k8s index {i}"));
    }
    let merge = container_script(&docs("k8s-merge-job.yaml"));
    assert!(merge.contains("merge --out"), "{merge}");
    let mut c = Command::new("sh");
    c.arg("-c").arg(&merge);
    env(&mut c, &k8s_out);
    run(&mut c, "k8s merge");
    assert_eq!(
        std::fs::read(&one).unwrap(),
        std::fs::read(&k8s_out).unwrap(),
        "Kubernetes tiles merged differ from one run"
    );
}
