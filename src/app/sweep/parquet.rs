//! `results.parquet`: a sweep's `results.csv` with typed columns, for pandas and polars
//! (`pandas.read_parquet`, `polars.read_parquet`). Each column is INT64 when every value is an
//! integer, DOUBLE when every value is a number, else a UTF-8 string; an empty cell is a null.
//! One row group, no compression (the parquet crate without arrow or codecs).

use std::path::Path;
use std::sync::Arc;

use parquet::basic::{LogicalType, Repetition, Type as Physical};
use parquet::data_type::{ByteArray, ByteArrayType, DoubleType, Int64Type};
use parquet::file::writer::SerializedFileWriter;
use parquet::schema::types::Type;

use crate::Error;

/// A column's type, from its values.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Kind {
    Int,
    Float,
    Text,
}

fn kind(values: &[&str]) -> Kind {
    let present = || values.iter().filter(|v| !v.is_empty());
    if present().all(|v| v.parse::<i64>().is_ok()) {
        Kind::Int
    } else if present().all(|v| v.parse::<f64>().is_ok()) {
        Kind::Float
    } else {
        Kind::Text
    }
}

/// Write `dir/results.parquet` from `dir/results.csv` (atomically: a temporary file renamed).
pub fn write_results(dir: &Path) -> Result<(), Error> {
    let csv_path = dir.join("results.csv");
    let text = std::fs::read_to_string(&csv_path)
        .map_err(|e| Error::Runtime(format!("{}: {}", csv_path.display(), crate::io_reason(&e))))?;
    let mut reader = csv::Reader::from_reader(text.as_bytes());
    let names: Vec<String> = reader
        .headers()
        .map_err(|e| Error::Runtime(format!("{}: {e}", csv_path.display())))?
        .iter()
        .map(String::from)
        .collect();
    let rows: Vec<csv::StringRecord> = reader
        .records()
        .collect::<Result<_, _>>()
        .map_err(|e| Error::Runtime(format!("{}: {e}", csv_path.display())))?;
    let column = |k: usize| rows.iter().map(|r| r.get(k).unwrap_or("")).collect::<Vec<&str>>();
    let kinds: Vec<Kind> = (0..names.len()).map(|k| kind(&column(k))).collect();
    let bad =
        |e: parquet::errors::ParquetError| Error::Runtime(format!("{}: {e}", dir.join("results.parquet").display()));
    let fields = names
        .iter()
        .zip(&kinds)
        .map(|(n, k)| {
            let (physical, logical) = match k {
                Kind::Int => (Physical::INT64, None),
                Kind::Float => (Physical::DOUBLE, None),
                Kind::Text => (Physical::BYTE_ARRAY, Some(LogicalType::String)),
            };
            Type::primitive_type_builder(n, physical)
                .with_repetition(Repetition::OPTIONAL)
                .with_logical_type(logical)
                .build()
                .map(Arc::new)
        })
        .collect::<Result<Vec<_>, _>>()
        .map_err(bad)?;
    let schema = Arc::new(Type::group_type_builder("results").with_fields(fields).build().map_err(bad)?);
    let tmp = dir.join(".results.parquet.tmp");
    let file = std::fs::File::create(&tmp)
        .map_err(|e| Error::Runtime(format!("{}: {}", tmp.display(), crate::io_reason(&e))))?;
    let mut writer = SerializedFileWriter::new(file, schema, Default::default()).map_err(bad)?;
    let mut group = writer.next_row_group().map_err(bad)?;
    let mut k = 0;
    while let Some(mut col) = group.next_column().map_err(bad)? {
        let values = column(k);
        let defs: Vec<i16> = values.iter().map(|v| (!v.is_empty()) as i16).collect();
        let present = values.iter().filter(|v| !v.is_empty());
        match kinds[k] {
            Kind::Int => {
                let v: Vec<i64> = present.map(|v| v.parse().unwrap_or(0)).collect();
                col.typed::<Int64Type>().write_batch(&v, Some(&defs), None).map_err(bad)?;
            }
            Kind::Float => {
                let v: Vec<f64> = present.map(|v| v.parse().unwrap_or(f64::NAN)).collect();
                col.typed::<DoubleType>().write_batch(&v, Some(&defs), None).map_err(bad)?;
            }
            Kind::Text => {
                let v: Vec<ByteArray> = present.map(|v| ByteArray::from(v.as_bytes().to_vec())).collect();
                col.typed::<ByteArrayType>().write_batch(&v, Some(&defs), None).map_err(bad)?;
            }
        }
        col.close().map_err(bad)?;
        k += 1;
    }
    group.close().map_err(bad)?;
    writer.close().map_err(bad)?;
    std::fs::rename(&tmp, dir.join("results.parquet"))
        .map_err(|e| Error::Runtime(format!("{}: {}", dir.join("results.parquet").display(), crate::io_reason(&e))))
}

#[cfg(test)]
mod tests {
    use super::*;
    use parquet::file::reader::{FileReader, SerializedFileReader};

    /// The columns come back typed, nulls where the CSV cell was empty.
    #[test]
    fn results_come_back_typed() {
        let dir = std::env::temp_dir().join(format!("smc-parquet-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(
            dir.join("results.csv"),
            "run,controller.kind,seed,true_rms,last_switch_s,error\n0,smc,1,1.5,2.25,\n1,\"kalman, x\",2,0.25,,boom\n",
        )
        .unwrap();
        write_results(&dir).unwrap();
        let r = SerializedFileReader::new(std::fs::File::open(dir.join("results.parquet")).unwrap()).unwrap();
        let schema = r.metadata().file_metadata().schema_descr();
        let types: Vec<(String, Physical)> =
            schema.columns().iter().map(|c| (c.name().to_string(), c.physical_type())).collect();
        assert_eq!(types[0], ("run".into(), Physical::INT64));
        assert_eq!(types[1], ("controller.kind".into(), Physical::BYTE_ARRAY));
        assert_eq!(types[3], ("true_rms".into(), Physical::DOUBLE));
        assert_eq!(r.metadata().file_metadata().num_rows(), 2);
        let rows: Vec<String> = r.get_row_iter(None).unwrap().map(|row| row.unwrap().to_string()).collect();
        assert!(rows[1].contains("kalman, x") && rows[1].contains("last_switch_s: null"), "{rows:?}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
