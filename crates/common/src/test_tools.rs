//! Tests that need a tool the build does not provide (a Vulkan driver, a Python with NumPy and SciPy, COLMAP,
//! generated fixtures). Without the tool such a test skips: it prints a line starting with `SKIPPED:` and passes,
//! so a machine without it still runs the rest of the suite.
//!
//! With `M2DEPTH_REQUIRE_TOOLS=1` in the environment (`.ci/run` sets it for its test command), a missing tool that
//! `.ci/run` installs fails the test instead, naming the tool and how `.ci/run` installs it: an install that
//! silently failed cannot leave CI green. A tool `.ci/run` does not install ([`Tool::ci_install`] is `None`: the
//! full-size Depth Anything V2 parity set, a RobustMVD checkout) keeps skipping even then.
//!
//! Every such test calls [`skip_or_fail`] where it would return early, and nothing else decides.

use std::io::Write;

/// The environment variable that turns the skip of a missing tool `.ci/run` installs into a failure (value `1`).
pub const REQUIRE_TOOLS_ENV: &str = "M2DEPTH_REQUIRE_TOOLS";

/// A tool some test needs and the build does not provide.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Tool {
    /// A wgpu adapter: a GPU, or lavapipe (Mesa's software Vulkan driver) on a machine without one.
    WgpuAdapter,
    /// A Python that imports NumPy and SciPy (the independent DTU protocol of `tools/dtu_eval_reference.py`).
    PythonNumpyScipy,
    /// A Python that imports NumPy (the RobustMVD exporter's checks, `tools/robustmvd_reference.py synthetic`).
    PythonNumpy,
    /// COLMAP's command-line program on the `PATH`.
    Colmap,
    /// The full-size Depth Anything V2 parity set in `tools/out/` (`vits.pth`, `vits_io.safetensors`), made by
    /// `tools/dav2_parity.py` with PyTorch and the official code.
    Dav2VitsFixture,
    /// A checkout of RobustMVD (`M2DEPTH_ROBUSTMVD`) and a Python that imports it.
    RobustMvd,
}

impl Tool {
    /// What the tool is, as a failure or skip message names it.
    pub fn name(self) -> &'static str {
        match self {
            Tool::WgpuAdapter => "a wgpu adapter (a GPU, or lavapipe, Mesa's software Vulkan driver)",
            Tool::PythonNumpyScipy => "a Python with NumPy and SciPy (M2DEPTH_PYTHON, tools/.venv or python3)",
            Tool::PythonNumpy => "a Python with NumPy (M2DEPTH_PYTHON, tools/.venv or python3)",
            Tool::Colmap => "`colmap` on the PATH",
            Tool::Dav2VitsFixture => "the full-size Depth Anything V2 parity set in tools/out/",
            Tool::RobustMvd => "a RobustMVD checkout (M2DEPTH_ROBUSTMVD) and a Python that imports it",
        }
    }

    /// How `.ci/run` installs the tool (what it installs, and how); `None` for one it does not install, whose tests skip even under
    /// `M2DEPTH_REQUIRE_TOOLS=1`.
    pub fn ci_install(self) -> Option<&'static str> {
        match self {
            Tool::WgpuAdapter => Some(
                "Debian's `mesa-vulkan-drivers`, with apt-get as root, when /usr/share/vulkan/icd.d/ has no \
                 lvp_icd*.json",
            ),
            Tool::PythonNumpyScipy | Tool::PythonNumpy => Some(
                "a venv at $M2DEPTH_PYENV (default ~/.cache/m2depth-pyenv) with `pip install numpy scipy`, its \
                 python exported as M2DEPTH_PYTHON",
            ),
            Tool::Colmap => Some("Debian's `colmap` package, with apt-get as root"),
            Tool::Dav2VitsFixture | Tool::RobustMvd => None,
        }
    }

    /// How to get the tool on one's own machine.
    pub fn how_to_get(self) -> &'static str {
        match self {
            Tool::WgpuAdapter => "install a Vulkan driver, e.g. `apt-get install mesa-vulkan-drivers`",
            Tool::PythonNumpyScipy | Tool::PythonNumpy => {
                "`python3 -m venv ~/.cache/m2depth-pyenv && ~/.cache/m2depth-pyenv/bin/pip install numpy scipy`, \
                 then M2DEPTH_PYTHON=~/.cache/m2depth-pyenv/bin/python"
            }
            Tool::Colmap => "`apt-get install colmap`",
            Tool::Dav2VitsFixture => "`tools/setup_venv.sh && tools/.venv/bin/python tools/dav2_parity.py`",
            Tool::RobustMvd => {
                "clone github.com/lmb-freiburg/robustmvd, set M2DEPTH_ROBUSTMVD to it (and M2DEPTH_ROBUSTMVD_PYTHON \
                 to a Python with its requirements)"
            }
        }
    }
}

/// Whether the environment asks for the tools `.ci/run` installs (`M2DEPTH_REQUIRE_TOOLS=1`).
pub fn tools_required() -> bool {
    std::env::var(REQUIRE_TOOLS_ENV).is_ok_and(|v| v.trim() == "1")
}

/// What a test does about a missing tool: skip with this message, or fail with it.
#[derive(Debug, PartialEq, Eq)]
enum Verdict {
    Skip(String),
    Fail(String),
}

fn verdict(tool: Tool, test: &str, why: &str, required: bool) -> Verdict {
    match (required, tool.ci_install()) {
        (true, Some(install)) => Verdict::Fail(format!(
            "{test}: {why}: {REQUIRE_TOOLS_ENV}=1 requires {}, which .ci/run installs: {install}; see the \
             install's message earlier in its log (without the variable, or with {REQUIRE_TOOLS_ENV}=0, the test \
             skips)",
            tool.name()
        )),
        (true, None) => Verdict::Skip(format!(
            "SKIPPED: {test}: {why} (.ci/run does not install {}, so {REQUIRE_TOOLS_ENV}=1 does not require it; \
             to run it: {})",
            tool.name(),
            tool.how_to_get()
        )),
        (false, _) => Verdict::Skip(format!("SKIPPED: {test}: {why} (to run it: {})", tool.how_to_get())),
    }
}

/// Called by the test `test` where it would stop because `tool` is missing (`why`: what was looked for and not
/// found), before it returns. With `M2DEPTH_REQUIRE_TOOLS=1` and a tool `.ci/run` installs, it panics, failing the
/// test with a message that names the tool and how `.ci/run` installs it. Otherwise it prints the skip, a line
/// starting with `SKIPPED:`, straight to stderr (which the test harness does not capture, so the skip shows in
/// every run) and to the captured stdout (for `--nocapture` and the harness's reports), and the test goes on to
/// return.
#[track_caller]
pub fn skip_or_fail(tool: Tool, test: &str, why: &str) {
    match verdict(tool, test, why, tools_required()) {
        Verdict::Fail(msg) => panic!("{msg}"),
        Verdict::Skip(msg) => {
            let _ = writeln!(std::io::stderr().lock(), "{msg}");
            println!("{msg}");
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const ALL: [Tool; 6] = [
        Tool::WgpuAdapter,
        Tool::PythonNumpyScipy,
        Tool::PythonNumpy,
        Tool::Colmap,
        Tool::Dav2VitsFixture,
        Tool::RobustMvd,
    ];

    #[test]
    fn a_missing_tool_ci_installs_fails_only_when_required() {
        // (`std::env::set_var` needs `unsafe` in edition 2024, which the workspace forbids: the decision is
        // tested with the variable's reading passed in.)
        for tool in [Tool::WgpuAdapter, Tool::PythonNumpyScipy, Tool::PythonNumpy, Tool::Colmap] {
            let Verdict::Fail(msg) = verdict(tool, "t", "not found", true) else { panic!("{tool:?} must fail") };
            assert!(msg.contains(tool.name()) && msg.contains(".ci/run installs"), "{msg}");
            assert!(msg.contains(tool.ci_install().unwrap()) && msg.starts_with("t: not found"), "{msg}");
            assert!(
                matches!(verdict(tool, "t", "not found", false), Verdict::Skip(m) if m.starts_with("SKIPPED: t: "))
            );
        }
    }

    #[test]
    fn a_tool_ci_does_not_install_always_skips() {
        for tool in [Tool::Dav2VitsFixture, Tool::RobustMvd] {
            assert_eq!(tool.ci_install(), None);
            for required in [false, true] {
                let Verdict::Skip(msg) = verdict(tool, "t", "absent", required) else { panic!("{tool:?} skips") };
                assert!(msg.starts_with("SKIPPED: t: absent") && msg.contains(tool.how_to_get()), "{msg}");
            }
        }
    }

    #[test]
    fn every_tool_says_how_to_get_it() {
        for tool in ALL {
            assert!(!tool.name().is_empty() && !tool.how_to_get().is_empty(), "{tool:?}");
        }
    }
}
