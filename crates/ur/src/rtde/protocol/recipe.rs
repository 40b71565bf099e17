//! Recipes: the ordered, typed variables of one direction's data packages.

use super::{DataPackage, FieldType, Package, Reader, Value};
use crate::rtde::error::RtdeError;

/// A recipe: the ordered variables of one direction's data packages, under one id.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Recipe {
    /// The id the server assigned (1..=255).
    pub id: u8,
    /// Variable names, in order.
    pub names: Vec<String>,
    /// Their types, in the same order.
    pub types: Vec<FieldType>,
}

impl Recipe {
    /// A recipe, checking that there is one type per name.
    pub fn new(id: u8, names: Vec<String>, types: Vec<FieldType>) -> Result<Self, RtdeError> {
        if names.len() != types.len() {
            return Err(RtdeError::RecipeShape {
                recipe_id: id,
                names: names.len(),
                types: types.len(),
            });
        }
        Ok(Self { id, names, types })
    }

    /// Bytes the packed fields take (the data payload after the recipe id).
    pub fn payload_size(&self) -> usize {
        self.types.iter().map(|t| t.size()).sum()
    }

    /// Position of a variable in the recipe.
    pub fn index_of(&self, name: &str) -> Option<usize> {
        self.names.iter().position(|n| n == name)
    }

    /// Packs one value per field, checking count and types. Returns the payload that follows
    /// the recipe id in a `'U'` package.
    pub fn pack(&self, values: &[Value]) -> Result<Vec<u8>, RtdeError> {
        if values.len() != self.types.len() {
            return Err(RtdeError::ValueCount {
                recipe_id: self.id,
                expected: self.types.len(),
                actual: values.len(),
            });
        }
        let mut out = Vec::with_capacity(self.payload_size());
        for (index, (value, &expected)) in values.iter().zip(&self.types).enumerate() {
            if value.field_type() != expected {
                return Err(RtdeError::ValueType {
                    recipe_id: self.id,
                    index,
                    name: self.names.get(index).cloned().unwrap_or_default(),
                    expected,
                    actual: value.field_type(),
                });
            }
            value.encode_into(&mut out);
        }
        Ok(out)
    }

    /// [`pack`](Self::pack), wrapped into a `'U'` package with this recipe's id.
    pub fn to_package(&self, values: &[Value]) -> Result<Package, RtdeError> {
        Ok(Package::Data(DataPackage {
            recipe_id: self.id,
            payload: self.pack(values)?,
        }))
    }

    /// Unpacks a data payload (the bytes after the recipe id), checking its length exactly
    /// and every `BOOL` byte.
    pub fn unpack(&self, payload: &[u8]) -> Result<Vec<Value>, RtdeError> {
        let expected = self.payload_size();
        if payload.len() != expected {
            return Err(RtdeError::DataLength {
                recipe_id: self.id,
                expected,
                actual: payload.len(),
            });
        }
        let mut reader = Reader {
            bytes: payload,
            package: 'U',
        };
        self.types
            .iter()
            .enumerate()
            .map(|(i, &t)| {
                let name = self.names.get(i).map_or("", String::as_str);
                Value::read(t, &mut reader, name)
            })
            .collect()
    }

    /// [`unpack`](Self::unpack) of a data package, checking its recipe id.
    pub fn unpack_package(&self, data: &DataPackage) -> Result<Vec<Value>, RtdeError> {
        if data.recipe_id != self.id {
            return Err(RtdeError::RecipeMismatch {
                expected: self.id,
                actual: data.recipe_id,
            });
        }
        self.unpack(&data.payload)
    }
}
