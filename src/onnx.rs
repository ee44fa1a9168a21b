//! onnxruntime through `ort` with `load-dynamic`: the shared library of the `onnxruntime`
//! wheel that `scripts/setup.sh` installs is found at run time (`ORT_DYLIB_PATH`, else the
//! wheel's `capi/` folder, asked of Python), loaded once per process, and every model is
//! checked against the contract its stage declares before it runs: input and output names,
//! element types and shapes (a dimension of -1 in the contract, or symbolic in the file, is
//! free), so a foreign model that does not fit is refused naming the tensor.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use ort::session::Session;
use ort::value::{TensorElementType, ValueType};

use crate::error::{Error, Result};

const HOW_TO_GET: &str = "run scripts/setup.sh (pip install onnxruntime==1.32.0) or set ORT_DYLIB_PATH to libonnxruntime.so";

/// The onnxruntime shared library: `ORT_DYLIB_PATH`, else the installed wheel's.
pub fn locate() -> Result<PathBuf> {
    if let Ok(p) = std::env::var("ORT_DYLIB_PATH") {
        let p = PathBuf::from(p);
        return if p.is_file() { Ok(p) } else { Err(Error::Runtime(format!("ORT_DYLIB_PATH={}: no such file ({HOW_TO_GET})", p.display()))) };
    }
    let script = "import importlib.util as u, os\ns = u.find_spec('onnxruntime')\nprint(os.path.join(s.submodule_search_locations[0], 'capi') if s else '')";
    for py in ["python3", "python"] {
        let Ok(out) = std::process::Command::new(py).args(["-c", script]).output() else { continue };
        let dir = PathBuf::from(String::from_utf8_lossy(&out.stdout).trim());
        if !out.status.success() || dir.as_os_str().is_empty() {
            continue;
        }
        let mut libs: Vec<PathBuf> = std::fs::read_dir(&dir).map_err(|e| Error::io(&dir, e))?.filter_map(|e| e.ok().map(|e| e.path())).filter(|p| p.file_name().and_then(|n| n.to_str()).is_some_and(|n| n.starts_with("libonnxruntime.so"))).collect();
        libs.sort();
        if let Some(lib) = libs.pop() {
            return Ok(lib);
        }
    }
    Err(Error::Runtime(format!("onnxruntime was not found: {HOW_TO_GET}")))
}

static ENV: OnceLock<std::result::Result<ort::environment::Environment, String>> = OnceLock::new();

/// The process's onnxruntime environment (the library loaded on first use).
pub fn environment() -> Result<&'static ort::environment::Environment> {
    ENV.get_or_init(|| {
        let lib = locate().map_err(|e| e.to_string())?;
        let builder = ort::init_from(&lib).map_err(|e| format!("{}: cannot load onnxruntime: {e}", lib.display()))?;
        builder.with_name("afford2act").build().map_err(|e| format!("{}: onnxruntime environment: {e}", lib.display()))
    })
    .as_ref()
    .map_err(|e| Error::Runtime(e.clone()))
}

/// One tensor of a stage's contract: name, and shape with -1 for a free dimension.
#[derive(Debug, Clone)]
pub struct Spec {
    pub name: &'static str,
    pub shape: Vec<i64>,
}

impl Spec {
    pub fn new(name: &'static str, shape: &[i64]) -> Spec {
        Spec { name, shape: shape.to_vec() }
    }
}

fn describe(shape: &[i64]) -> String {
    format!("[{}]", shape.iter().map(|d| if *d < 0 { "?".to_string() } else { d.to_string() }).collect::<Vec<_>>().join(", "))
}

/// Loads `path` on one thread (deterministic, and the fastest for one small model per worker)
/// and checks it against `inputs` and `outputs` (float32 each).
pub fn session(path: &Path, inputs: &[Spec], outputs: &[Spec]) -> Result<Session> {
    if !path.is_file() {
        return Err(Error::Runtime(format!("{}: no such ONNX model", path.display())));
    }
    let env = environment()?;
    let fail = |e: ort::Error| Error::Parse { path: path.to_path_buf(), message: format!("not a loadable ONNX model: {e}") };
    let session = Session::builder(env)
        .map_err(fail)?
        .with_intra_threads(1)
        .map_err(|e| fail(e.into()))?
        .with_inter_threads(1)
        .map_err(|e| fail(e.into()))?
        .commit_from_file(path)
        .map_err(fail)?;
    for (what, want, have) in [("input", inputs, session.inputs()), ("output", outputs, session.outputs())] {
        for s in want {
            let Some(o) = have.iter().find(|o| o.name() == s.name) else {
                let names: Vec<&str> = have.iter().map(|o| o.name()).collect();
                return Err(Error::invalid(path, format!("{what} '{}'", s.name), format!("is missing (the model's {what}s: {}); expected float32 {}", names.join(", "), describe(&s.shape))));
            };
            check(path, what, s, o.dtype())?;
        }
    }
    Ok(session)
}

fn check(path: &Path, what: &str, s: &Spec, t: &ValueType) -> Result<()> {
    let field = format!("{what} '{}'", s.name);
    if t.tensor_type() != Some(TensorElementType::Float32) {
        return Err(Error::invalid(path, field, format!("is {t}, expected a float32 tensor {}", describe(&s.shape))));
    }
    let shape: &[i64] = t.tensor_shape().map(|s| &s[..]).unwrap_or(&[]);
    let fits = shape.len() == s.shape.len() && shape.iter().zip(&s.shape).all(|(h, w)| *w < 0 || *h < 0 || h == w);
    if !fits {
        return Err(Error::invalid(path, field, format!("has shape {}, expected {}", describe(shape), describe(&s.shape))));
    }
    Ok(())
}

/// Runs `session` on float32 inputs (name, shape, data) and returns the named outputs' data.
pub fn run(session: &mut Session, path: &Path, inputs: Vec<(&'static str, Vec<i64>, Vec<f32>)>, outputs: &[&str]) -> Result<Vec<Vec<f32>>> {
    let err = |e: ort::Error| Error::Runtime(format!("{}: onnxruntime: {e}", path.display()));
    let mut values = Vec::new();
    for (name, shape, data) in inputs {
        values.push((std::borrow::Cow::from(name), ort::session::SessionInputValue::from(ort::value::Tensor::from_array((shape, data)).map_err(err)?)));
    }
    let out = session.run(values).map_err(err)?;
    outputs
        .iter()
        .map(|n| {
            let v = out.get(*n).ok_or_else(|| Error::Runtime(format!("{}: the model gave no output '{n}'", path.display())))?;
            let (_, data) = v.try_extract_tensor::<f32>().map_err(err)?;
            if data.iter().any(|x| !x.is_finite()) {
                return Err(Error::Runtime(format!("{}: output '{n}' holds NaN or infinite values", path.display())));
            }
            Ok(data.to_vec())
        })
        .collect()
}
