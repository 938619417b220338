//! numpy arrays to the library's types and back, with the checks that name the argument
//! and the problem (dtype, shape, NaN, empty).

use numpy::ndarray::{Array1, Array2, Array3};
use numpy::{IntoPyArray, PyArrayDyn, PyArrayMethods, PyUntypedArray, PyUntypedArrayMethods};
use pyo3::exceptions::{PyTypeError, PyValueError};
use pyo3::prelude::*;
use uvtrack::geom::TriMesh2;
use uvtrack::image::Image;

/// An option's value, or a `TypeError` naming the option.
pub fn option<'py, T: FromPyObjectOwned<'py>>(name: &str, v: &Bound<'py, PyAny>) -> PyResult<T> {
    v.extract::<T>().map_err(|e| {
        let e: PyErr = e.into();
        PyTypeError::new_err(format!(
            "option {name}={}: {}",
            v.repr().map(|r| r.to_string()).unwrap_or_default(),
            e.value(v.py())
        ))
    })
}

/// `TypeError` for unknown keyword arguments of `func`, naming them and the known ones.
pub fn refuse_unknown(func: &str, unknown: &[String], known: &str) -> PyResult<()> {
    if unknown.is_empty() {
        return Ok(());
    }
    let names: Vec<String> = unknown.iter().map(|k| format!("'{k}'")).collect();
    Err(PyTypeError::new_err(format!(
        "{func}() got unexpected keyword argument{} {} (known: {known})",
        if unknown.len() > 1 { "s" } else { "" },
        names.join(", ")
    )))
}

/// The array behind `obj`, or a `ValueError` naming `name`.
fn untyped<'a, 'py>(
    name: &str,
    obj: &'a Bound<'py, PyAny>,
) -> PyResult<&'a Bound<'py, PyUntypedArray>> {
    obj.cast::<PyUntypedArray>().map_err(|_| {
        PyValueError::new_err(format!(
            "{name}: expected a numpy array, got {}",
            obj.get_type()
                .name()
                .map(|n| n.to_string())
                .unwrap_or_else(|_| "an object".into())
        ))
    })
}

fn dtype_name(a: &Bound<'_, PyUntypedArray>) -> String {
    a.dtype().to_string()
}

/// An image argument: (H, W) or (H, W, 3), uint8 (0..255) or float32 (nominally 0..1), as a
/// planar image in [0, 1].
pub fn image(name: &str, obj: &Bound<'_, PyAny>) -> PyResult<Image> {
    let a = untyped(name, obj)?;
    let shape = a.shape().to_vec();
    let (h, w, c) = match shape.as_slice() {
        [h, w] => (*h, *w, 1),
        [h, w, 3] => (*h, *w, 3),
        _ => {
            return Err(PyValueError::new_err(format!(
                "{name}: shape {shape:?}, expected (H, W) or (H, W, 3)"
            )))
        }
    };
    if h == 0 || w == 0 {
        return Err(PyValueError::new_err(format!(
            "{name}: empty image (shape {shape:?})"
        )));
    }
    let interleaved: Vec<f32> = if let Ok(u) = obj.cast::<PyArrayDyn<u8>>() {
        let r = u.readonly();
        // the image reader's scaling, so that a PNG's bytes give what the CLI reads
        let k = 1.0 / 255.0;
        r.as_array().iter().map(|&x| x as f32 * k).collect()
    } else if let Ok(f) = obj.cast::<PyArrayDyn<f32>>() {
        let r = f.readonly();
        let v: Vec<f32> = r.as_array().iter().copied().collect();
        if let Some(i) = v.iter().position(|x| !x.is_finite()) {
            let (p, ch) = (i / c, i % c);
            return Err(PyValueError::new_err(format!(
                "{name}: value {} at row {}, column {}{} is not finite",
                v[i],
                p / w,
                p % w,
                if c > 1 {
                    format!(", channel {ch}")
                } else {
                    String::new()
                }
            )));
        }
        v
    } else {
        return Err(PyValueError::new_err(format!(
            "{name}: dtype {}, expected uint8 or float32",
            dtype_name(a)
        )));
    };
    // (H, W, C) in logical order → planes
    let n = w * h;
    let mut data = vec![0.0f32; n * c];
    for (i, x) in interleaved.iter().enumerate() {
        data[(i % c) * n + i / c] = *x;
    }
    Ok(Image::from_planes(w, h, c, data))
}

/// A 2-D mesh argument: points (N, 2) float32 in texels, triangles (T, 3) int64 (the
/// Python side converts the dtypes).
pub fn mesh2(points: &Bound<'_, PyAny>, triangles: &Bound<'_, PyAny>) -> PyResult<TriMesh2> {
    let p = untyped("mesh points", points)?;
    let t = untyped("mesh triangles", triangles)?;
    let (ps, ts) = (p.shape().to_vec(), t.shape().to_vec());
    if ps.len() != 2 || ps[1] != 2 || ps[0] == 0 {
        return Err(PyValueError::new_err(format!(
            "mesh points: shape {ps:?}, expected (N, 2) with N > 0"
        )));
    }
    if ts.len() != 2 || ts[1] != 3 || ts[0] == 0 {
        return Err(PyValueError::new_err(format!(
            "mesh triangles: shape {ts:?}, expected (T, 3) with T > 0"
        )));
    }
    let pv: Vec<f32> = points
        .cast::<PyArrayDyn<f32>>()
        .map_err(|_| {
            PyValueError::new_err(format!(
                "mesh points: dtype {}, expected float32",
                dtype_name(p)
            ))
        })?
        .readonly()
        .as_array()
        .iter()
        .copied()
        .collect();
    let tv: Vec<i64> = triangles
        .cast::<PyArrayDyn<i64>>()
        .map_err(|_| {
            PyValueError::new_err(format!(
                "mesh triangles: dtype {}, expected int64",
                dtype_name(t)
            ))
        })?
        .readonly()
        .as_array()
        .iter()
        .copied()
        .collect();
    let n = ps[0] as i64;
    if let Some(i) = tv.iter().position(|&i| i < 0 || i >= n) {
        return Err(PyValueError::new_err(format!(
            "mesh triangles: triangle {} has index {}, the mesh has {n} points",
            i / 3,
            tv[i]
        )));
    }
    let verts: Vec<[f32; 2]> = pv.chunks_exact(2).map(|c| [c[0], c[1]]).collect();
    let tris: Vec<[u32; 3]> = tv
        .chunks_exact(3)
        .map(|c| [c[0] as u32, c[1] as u32, c[2] as u32])
        .collect();
    TriMesh2::new(verts, tris).map_err(|e| PyValueError::new_err(format!("mesh: {e}")))
}

/// Rows of `N` values as an (rows, N) array.
pub fn rows<'py, T: numpy::Element + Copy, const N: usize>(
    py: Python<'py>,
    v: &[[T; N]],
) -> PyResult<Bound<'py, PyAny>> {
    let flat: Vec<T> = v.iter().flatten().copied().collect();
    let a = Array2::from_shape_vec((v.len(), N), flat)
        .map_err(|e| PyValueError::new_err(e.to_string()))?;
    Ok(a.into_pyarray(py).into_any())
}

/// A vector as a 1-D array.
pub fn vector<'py, T: numpy::Element>(py: Python<'py>, v: Vec<T>) -> Bound<'py, PyAny> {
    Array1::from_vec(v).into_pyarray(py).into_any()
}

/// A flow field as (H, W, 2) float32 (u, v).
pub fn flow_array<'py>(
    py: Python<'py>,
    u: &[f32],
    v: &[f32],
    w: usize,
    h: usize,
) -> PyResult<Bound<'py, PyAny>> {
    let mut d = Vec::with_capacity(2 * u.len());
    for (a, b) in u.iter().zip(v) {
        d.push(*a);
        d.push(*b);
    }
    let a =
        Array3::from_shape_vec((h, w, 2), d).map_err(|e| PyValueError::new_err(e.to_string()))?;
    Ok(a.into_pyarray(py).into_any())
}

/// A planar image as float32, (H, W) for one channel, else (H, W, C).
pub fn image_array<'py>(py: Python<'py>, img: &Image) -> PyResult<Bound<'py, PyAny>> {
    let (w, h, c) = (img.width, img.height, img.channels);
    let n = w * h;
    if c == 1 {
        let a = Array2::from_shape_vec((h, w), img.data.clone())
            .map_err(|e| PyValueError::new_err(e.to_string()))?;
        return Ok(a.into_pyarray(py).into_any());
    }
    let mut d = vec![0.0f32; n * c];
    for (i, x) in d.iter_mut().enumerate() {
        *x = img.data[(i % c) * n + i / c];
    }
    let a =
        Array3::from_shape_vec((h, w, c), d).map_err(|e| PyValueError::new_err(e.to_string()))?;
    Ok(a.into_pyarray(py).into_any())
}

/// A planar image as (H, W, 3) uint8 (grey repeated in the three channels).
pub fn rgb8<'py>(py: Python<'py>, img: &Image) -> PyResult<Bound<'py, PyAny>> {
    let (w, h) = (img.width, img.height);
    let n = w * h;
    let mut d = vec![0u8; n * 3];
    for (i, x) in d.iter_mut().enumerate() {
        let c = (i % 3).min(img.channels - 1);
        *x = (img.data[c * n + i / 3].clamp(0.0, 1.0) * 255.0).round() as u8;
    }
    let a =
        Array3::from_shape_vec((h, w, 3), d).map_err(|e| PyValueError::new_err(e.to_string()))?;
    Ok(a.into_pyarray(py).into_any())
}
