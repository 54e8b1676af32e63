//! Arrow columns as LeRobot (through Hugging Face `datasets`) lays them out in parquet, built for writing and
//! read back into plain Rust values: scalars, fixed-size float lists, `Image` structs of PNG bytes and a path.

use std::sync::Arc;

use anyhow::{bail, Context};
use arrow_array::cast::AsArray;
use arrow_array::types::{Float32Type, Float64Type, Int16Type, Int32Type, Int64Type, Int8Type, UInt8Type};
use arrow_array::{Array, ArrayRef, BinaryArray, FixedSizeListArray, Float32Array, StringArray, StructArray};
use arrow_schema::{DataType, Field, Fields};

/// The `datasets.Image` struct: encoded bytes and an optional original path.
pub fn image_fields() -> Fields {
    Fields::from(vec![Field::new("bytes", DataType::Binary, true), Field::new("path", DataType::Utf8, true)])
}

pub fn image_type() -> DataType {
    DataType::Struct(image_fields())
}

pub fn vector_type(dim: usize) -> DataType {
    DataType::FixedSizeList(Arc::new(Field::new("item", DataType::Float32, true)), dim as i32)
}

/// `[rows * dim]` values as a fixed-size list column (`datasets.Sequence(float32, length=dim)`).
pub fn vector_column(values: Vec<f32>, dim: usize) -> anyhow::Result<ArrayRef> {
    let field = Arc::new(Field::new("item", DataType::Float32, true));
    let list = FixedSizeListArray::try_new(field, dim as i32, Arc::new(Float32Array::from(values)), None)?;
    Ok(Arc::new(list))
}

/// Encoded images as an `Image` struct column, path left null (the bytes are embedded).
pub fn image_column(encoded: &[Vec<u8>]) -> anyhow::Result<ArrayRef> {
    let bytes = BinaryArray::from_iter_values(encoded.iter());
    let paths = StringArray::from(vec![None::<&str>; encoded.len()]);
    Ok(Arc::new(StructArray::try_new(image_fields(), vec![Arc::new(bytes), Arc::new(paths)], None)?))
}

/// Every value of a numeric array (any integer or float type) as f32; nulls are refused.
pub fn numbers(array: &dyn Array) -> anyhow::Result<Vec<f32>> {
    if array.null_count() > 0 {
        bail!("{} of {} values are null", array.null_count(), array.len());
    }
    macro_rules! prim {
        ($t:ty) => {
            array.as_primitive::<$t>().values().iter().map(|&v| v as f32).collect()
        };
    }
    Ok(match array.data_type() {
        DataType::Float32 => array.as_primitive::<Float32Type>().values().to_vec(),
        DataType::Float64 => prim!(Float64Type),
        DataType::Int64 => prim!(Int64Type),
        DataType::Int32 => prim!(Int32Type),
        DataType::Int16 => prim!(Int16Type),
        DataType::Int8 => prim!(Int8Type),
        DataType::UInt8 => prim!(UInt8Type),
        DataType::Boolean => array.as_boolean().iter().map(|b| f32::from(u8::from(b.unwrap_or(false)))).collect(),
        other => bail!("type {other} is not numeric"),
    })
}

/// A column of `rows` frames with `dim` numbers each, flattened: a scalar column (dim 1), a fixed-size list or
/// a list whose every row has `dim` values.
pub fn vectors(array: &dyn Array, dim: usize) -> anyhow::Result<Vec<f32>> {
    let rows = array.len();
    let values = match array.data_type() {
        DataType::FixedSizeList(_, size) => {
            let list = array.as_fixed_size_list();
            if *size as usize != dim {
                bail!("rows hold {size} values, the feature's shape says {dim}");
            }
            let offset = list.offset() * dim;
            numbers(list.values().slice(offset, rows * dim).as_ref())?
        }
        DataType::List(_) | DataType::LargeList(_) => {
            let (values, offsets): (ArrayRef, Vec<usize>) = match array.data_type() {
                DataType::List(_) => {
                    let l = array.as_list::<i32>();
                    (l.values().clone(), l.value_offsets().iter().map(|&o| o as usize).collect())
                }
                _ => {
                    let l = array.as_list::<i64>();
                    (l.values().clone(), l.value_offsets().iter().map(|&o| o as usize).collect())
                }
            };
            if let Some(r) = offsets.windows(2).position(|w| w[1] - w[0] != dim) {
                bail!("row {r} holds {} values, the feature's shape says {dim}", offsets[r + 1] - offsets[r]);
            }
            numbers(values.slice(offsets[0], rows * dim).as_ref())?
        }
        _ if dim == 1 => numbers(array)?,
        other => bail!("type {other} is not a vector of {dim}"),
    };
    Ok(values)
}

/// The encoded bytes of each row of an `Image` struct column; a row without bytes yields its path instead.
pub fn image_bytes(array: &dyn Array) -> anyhow::Result<Vec<Result<Vec<u8>, String>>> {
    let s = array.as_struct_opt().context("not an Image struct {bytes, path}")?;
    let bytes = s.column_by_name("bytes").context("Image struct lacks `bytes`")?;
    let path = s.column_by_name("path");
    let binary: Vec<Option<&[u8]>> = match bytes.data_type() {
        DataType::Binary => bytes.as_binary::<i32>().iter().collect(),
        DataType::LargeBinary => bytes.as_binary::<i64>().iter().collect(),
        other => bail!("Image `bytes` has type {other}"),
    };
    let paths: Vec<Option<String>> = match path.map(|p| (p.data_type().clone(), p)) {
        Some((DataType::Utf8, p)) => p.as_string::<i32>().iter().map(|s| s.map(str::to_string)).collect(),
        Some((DataType::LargeUtf8, p)) => p.as_string::<i64>().iter().map(|s| s.map(str::to_string)).collect(),
        _ => vec![None; binary.len()],
    };
    Ok(binary
        .into_iter()
        .zip(paths)
        .enumerate()
        .map(|(row, (b, p))| match (b, p) {
            (Some(b), _) => Ok(b.to_vec()),
            (None, Some(p)) => Err(p),
            (None, None) => Err(format!("row {row} has neither bytes nor a path")),
        })
        .collect())
}

/// A string column (plain or large) as owned strings; nulls become empty.
pub fn strings(array: &dyn Array) -> anyhow::Result<Vec<String>> {
    Ok(match array.data_type() {
        DataType::Utf8 => array.as_string::<i32>().iter().map(|s| s.unwrap_or_default().to_string()).collect(),
        DataType::LargeUtf8 => array.as_string::<i64>().iter().map(|s| s.unwrap_or_default().to_string()).collect(),
        DataType::Utf8View => array.as_string_view().iter().map(|s| s.unwrap_or_default().to_string()).collect(),
        other => bail!("type {other} is not a string"),
    })
}

/// A list-of-strings column (the episodes' `tasks`).
pub fn string_lists(array: &dyn Array) -> anyhow::Result<Vec<Vec<String>>> {
    let (values, offsets): (ArrayRef, Vec<usize>) = match array.data_type() {
        DataType::List(_) => {
            let l = array.as_list::<i32>();
            (l.values().clone(), l.value_offsets().iter().map(|&o| o as usize).collect())
        }
        DataType::LargeList(_) => {
            let l = array.as_list::<i64>();
            (l.values().clone(), l.value_offsets().iter().map(|&o| o as usize).collect())
        }
        other => bail!("type {other} is not a list of strings"),
    };
    let all = strings(values.as_ref())?;
    Ok(offsets.windows(2).map(|w| all[w[0]..w[1]].to_vec()).collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use arrow_array::{Int64Array, ListArray};

    #[test]
    fn vectors_read_back_from_every_layout() {
        let fixed = vector_column(vec![1.0, 2.0, 3.0, 4.0], 2).unwrap();
        assert_eq!(vectors(fixed.as_ref(), 2).unwrap(), vec![1.0, 2.0, 3.0, 4.0]);
        assert!(vectors(fixed.as_ref(), 3).unwrap_err().to_string().contains("shape says 3"));
        // A slice starts at its own offset.
        assert_eq!(vectors(fixed.slice(1, 1).as_ref(), 2).unwrap(), vec![3.0, 4.0]);
        let list =
            ListArray::from_iter_primitive::<Int64Type, _, _>(vec![Some(vec![Some(1), Some(2)]), Some(vec![Some(3)])]);
        assert!(vectors(&list, 2).unwrap_err().to_string().contains("row 1 holds 1"));
        let scalars = Int64Array::from(vec![7, 8]);
        assert_eq!(vectors(&scalars, 1).unwrap(), vec![7.0, 8.0]);
        let with_null = Int64Array::from(vec![Some(7), None]);
        assert!(numbers(&with_null).unwrap_err().to_string().contains("null"));
    }

    #[test]
    fn image_rows_give_bytes() {
        let col = image_column(&[vec![1, 2], vec![3]]).unwrap();
        let rows = image_bytes(col.as_ref()).unwrap();
        assert_eq!(rows, vec![Ok(vec![1, 2]), Ok(vec![3])]);
    }
}
