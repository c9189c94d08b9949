//! Typed access to the columns of a validated record batch, for the stages' Arrow adapters.
//!
//! [`Columns`] wraps a batch with the table it belongs to and where it came from, so that a
//! wrong type or an unexpected null is reported as "file, table, column, row" without every
//! adapter repeating the downcasting and the null checks.

use std::sync::Arc;

use arrow_array::{
    Array, BinaryArray, BooleanArray, Float32Array, Float64Array, Int32Array, Int64Array,
    ListArray, RecordBatch, StringArray, UInt32Array, UInt64Array,
};
use arrow_schema::{DataType, Field, FieldRef};

use crate::Table;
use crate::error::{Result, SchemaError};

/// The child field of every list column larc writes: named `item` and nullable, as Arrow's
/// `ListBuilder` produces it.
pub fn list_item(data_type: DataType) -> FieldRef {
    Arc::new(Field::new("item", data_type, true))
}

/// A list column's type with larc's item field.
pub fn list_of(data_type: DataType) -> DataType {
    DataType::List(list_item(data_type))
}

/// A record batch of a known table, with its origin for error messages.
#[derive(Clone, Copy)]
pub struct Columns<'a> {
    batch: &'a RecordBatch,
    table: Table,
    origin: &'a str,
}

macro_rules! typed {
    ($(#[$doc:meta])* $name:ident, $opt:ident, $array:ty, $dt:expr) => {
        $(#[$doc])*
        pub fn $name(&self, column: &'static str) -> Result<&'a $array> {
            let array = self.$opt(column)?;
            self.no_nulls(column, array)?;
            Ok(array)
        }

        /// The same column, where nulls are allowed.
        pub fn $opt(&self, column: &'static str) -> Result<&'a $array> {
            let array = self.raw(column, &$dt)?;
            array.as_any().downcast_ref::<$array>().ok_or_else(|| SchemaError::WrongType {
                origin: self.origin.to_owned(),
                table: self.table.name(),
                column: column.to_owned(),
                expected: $dt,
                found: array.data_type().clone(),
            })
        }
    };
}

impl<'a> Columns<'a> {
    /// Wraps `batch`, a batch of `table` read from `origin`.
    pub fn new(batch: &'a RecordBatch, table: Table, origin: &'a str) -> Self {
        Columns {
            batch,
            table,
            origin,
        }
    }

    /// Number of rows.
    pub fn len(&self) -> usize {
        self.batch.num_rows()
    }

    /// Whether the batch has no rows.
    pub fn is_empty(&self) -> bool {
        self.batch.num_rows() == 0
    }

    /// Where the batch came from.
    pub fn origin(&self) -> &'a str {
        self.origin
    }

    /// An error about a value in `column` at `row`.
    pub fn bad_value(
        &self,
        column: &'static str,
        row: usize,
        problem: impl Into<String>,
    ) -> SchemaError {
        SchemaError::BadValue {
            origin: self.origin.to_owned(),
            table: self.table.name(),
            column,
            row,
            problem: problem.into(),
        }
    }

    fn raw(&self, column: &'static str, expected: &DataType) -> Result<&'a dyn Array> {
        self.batch
            .column_by_name(column)
            .map(|a| a.as_ref())
            .ok_or_else(|| SchemaError::MissingColumn {
                origin: self.origin.to_owned(),
                table: self.table.name(),
                column: column.to_owned(),
                expected: expected.clone(),
                found: self
                    .batch
                    .schema()
                    .fields()
                    .iter()
                    .map(|f| f.name().clone())
                    .collect::<Vec<_>>()
                    .join(", "),
            })
    }

    fn no_nulls(&self, column: &'static str, array: &dyn Array) -> Result<()> {
        if array.null_count() == 0 {
            return Ok(());
        }
        let row = (0..array.len()).find(|&i| array.is_null(i)).unwrap_or(0);
        Err(SchemaError::UnexpectedNull {
            origin: self.origin.to_owned(),
            table: self.table.name(),
            column,
            row,
        })
    }

    typed!(
        /// A `UInt32` column without nulls.
        u32, u32_nullable, UInt32Array, DataType::UInt32
    );
    typed!(
        /// A `UInt64` column without nulls.
        u64, u64_nullable, UInt64Array, DataType::UInt64
    );
    typed!(
        /// An `Int32` column without nulls.
        i32, i32_nullable, Int32Array, DataType::Int32
    );
    typed!(
        /// An `Int64` column without nulls.
        i64, i64_nullable, Int64Array, DataType::Int64
    );
    typed!(
        /// A `Float32` column without nulls.
        f32, f32_nullable, Float32Array, DataType::Float32
    );
    typed!(
        /// A `Float64` column without nulls.
        f64, f64_nullable, Float64Array, DataType::Float64
    );
    typed!(
        /// A `Boolean` column without nulls.
        bool, bool_nullable, BooleanArray, DataType::Boolean
    );
    typed!(
        /// A `Utf8` column without nulls.
        utf8, utf8_nullable, StringArray, DataType::Utf8
    );
    typed!(
        /// A `Binary` column without nulls.
        binary, binary_nullable, BinaryArray, DataType::Binary
    );

    /// A list column without null lists, whose items are of type `item`. Returns the list array;
    /// use [`ListArray::value`] or the offsets with [`Columns::list_values`].
    pub fn list(&self, column: &'static str, item: DataType) -> Result<&'a ListArray> {
        let list = self.list_nullable(column, item)?;
        self.no_nulls(column, list)?;
        Ok(list)
    }

    /// The same list column, where null lists are allowed.
    pub fn list_nullable(&self, column: &'static str, item: DataType) -> Result<&'a ListArray> {
        let expected = list_of(item.clone());
        let array = self.raw(column, &expected)?;
        let wrong = || SchemaError::WrongType {
            origin: self.origin.to_owned(),
            table: self.table.name(),
            column: column.to_owned(),
            expected: expected.clone(),
            found: array.data_type().clone(),
        };
        let list = array
            .as_any()
            .downcast_ref::<ListArray>()
            .ok_or_else(wrong)?;
        if list.value_type() != item {
            return Err(wrong());
        }
        Ok(list)
    }

    /// The flat values of a list column of `Float32` items, without nulls, and its offsets.
    pub fn list_f32(&self, column: &'static str) -> Result<(&'a [i32], &'a [f32])> {
        let list = self.list(column, DataType::Float32)?;
        let values = flat::<Float32Array>(list)
            .ok_or_else(|| self.bad_value(column, 0, "list items are not Float32"))?;
        self.no_nulls(column, values)?;
        Ok((list.value_offsets(), values.values()))
    }

    /// The flat values of a list column of `UInt32` items, without nulls, and its offsets.
    pub fn list_u32(&self, column: &'static str) -> Result<(&'a [i32], &'a [u32])> {
        let list = self.list(column, DataType::UInt32)?;
        let values = flat::<UInt32Array>(list)
            .ok_or_else(|| self.bad_value(column, 0, "list items are not UInt32"))?;
        self.no_nulls(column, values)?;
        Ok((list.value_offsets(), values.values()))
    }

    /// The flat values of a list column of `UInt64` items, without nulls, and its offsets.
    pub fn list_u64(&self, column: &'static str) -> Result<(&'a [i32], &'a [u64])> {
        let list = self.list(column, DataType::UInt64)?;
        let values = flat::<UInt64Array>(list)
            .ok_or_else(|| self.bad_value(column, 0, "list items are not UInt64"))?;
        self.no_nulls(column, values)?;
        Ok((list.value_offsets(), values.values()))
    }

    /// The flat values of a list column of `Float64` items, without nulls, and its offsets.
    pub fn list_f64(&self, column: &'static str) -> Result<(&'a [i32], &'a [f64])> {
        let list = self.list(column, DataType::Float64)?;
        let values = flat::<Float64Array>(list)
            .ok_or_else(|| self.bad_value(column, 0, "list items are not Float64"))?;
        self.no_nulls(column, values)?;
        Ok((list.value_offsets(), values.values()))
    }
}

/// The child values of a list array, sliced to the part the list's offsets cover.
fn flat<A: Array + 'static>(list: &ListArray) -> Option<&A> {
    list.values().as_any().downcast_ref::<A>()
}

/// The range of row `row` in a list column's flat values, from its offsets.
pub fn list_range(offsets: &[i32], row: usize) -> std::ops::Range<usize> {
    let start = offsets.get(row).copied().unwrap_or(0).max(0) as usize;
    let end = offsets.get(row + 1).copied().unwrap_or(0).max(0) as usize;
    start..end.max(start)
}

#[cfg(test)]
mod tests {
    use super::*;
    use arrow_array::builder::{Float32Builder, ListBuilder};

    #[test]
    fn typed_access_reports_nulls_with_row() {
        let schema = Arc::new(arrow_schema::Schema::new(vec![Field::new(
            "frame_index",
            DataType::UInt32,
            true,
        )]));
        let batch = RecordBatch::try_new(
            schema,
            vec![Arc::new(UInt32Array::from(vec![Some(1), None]))],
        )
        .unwrap();
        let cols = Columns::new(&batch, Table::Frames, "f.parquet");
        let err = cols.u32("frame_index").unwrap_err().to_string();
        assert!(err.contains("null at row 1"), "{err}");
        assert_eq!(cols.u32_nullable("frame_index").unwrap().len(), 2);
        let err = cols.f32("frame_index").unwrap_err().to_string();
        assert!(err.contains("expected Float32"), "{err}");
        let err = cols.f32("width").unwrap_err().to_string();
        assert!(err.contains("`width` is missing"), "{err}");
    }

    #[test]
    fn list_values_and_ranges() {
        let mut b = ListBuilder::new(Float32Builder::new());
        b.values().append_slice(&[1.0, 2.0]);
        b.append(true);
        b.values().append_slice(&[3.0]);
        b.append(true);
        let list = b.finish();
        let schema = Arc::new(arrow_schema::Schema::new(vec![Field::new(
            "values",
            list.data_type().clone(),
            false,
        )]));
        let batch = RecordBatch::try_new(schema, vec![Arc::new(list)]).unwrap();
        let cols = Columns::new(&batch, Table::Descriptors, "d");
        let (offsets, values) = cols.list_f32("values").unwrap();
        assert_eq!(&values[list_range(offsets, 1)], &[3.0]);
        assert_eq!(&values[list_range(offsets, 0)], &[1.0, 2.0]);
        assert!(cols.list_u32("values").is_err());
    }
}
