//! VTK XML PolyData (`.vtp`) through the `vtkio` crate: a small builder for the one kind of file
//! the exporter writes (2D geometry at z = 0, cells of one kind, named cell or point arrays),
//! encoded as (uncompressed) base64 binary and written atomically. `vtkio` 0.6's zlib output
//! has a compression header the VTK library refuses ("Error reading compression header"), so
//! arrays are not compressed.
//!
//! Conventions shared by every exported file: coordinates in m as Float64 with z = 0; vectors
//! as three components (x, y, 0); second-order tensors as nine components in VTK's row-major
//! order `T_xx T_xy T_xz T_yx T_yy T_yz T_zx T_zy T_zz` with a zero z row and column, so that
//! ParaView's tensor glyphs and eigenvalue filters apply.

use std::path::Path;

use vtkio::model::{
    Attribute, Attributes, ByteOrder, DataSet, Piece, PolyDataPiece, Version, VertexNumbers,
};
use vtkio::xml::Compressor;
use vtkio::{IOBuffer, Vtk};

use super::ExportError;
use crate::store::write_atomic;

/// The kind of the cells of a file.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CellKind {
    /// One point per cell (a point cloud).
    Verts,
    /// Polylines (here: segments of two points).
    Lines,
    /// Closed polygons.
    Polys,
}

/// A PolyData set under construction: points, cells of one kind, arrays.
#[derive(Debug, Clone)]
pub struct PolyData {
    kind: CellKind,
    points: Vec<f64>,
    connectivity: Vec<u64>,
    offsets: Vec<u64>,
    cell_data: Vec<Attribute>,
    point_data: Vec<Attribute>,
}

impl PolyData {
    /// An empty set whose cells are of `kind`.
    pub fn new(kind: CellKind) -> Self {
        PolyData {
            kind,
            points: Vec::new(),
            connectivity: Vec::new(),
            offsets: Vec::new(),
            cell_data: Vec::new(),
            point_data: Vec::new(),
        }
    }

    /// Number of points so far.
    pub fn num_points(&self) -> usize {
        self.points.len() / 3
    }

    /// Number of cells so far.
    pub fn num_cells(&self) -> usize {
        self.offsets.len()
    }

    /// Appends a point (x, y, 0) in m; returns its index.
    pub fn push_point(&mut self, x: f64, y: f64) -> u64 {
        self.points.extend_from_slice(&[x, y, 0.0]);
        (self.num_points() - 1) as u64
    }

    /// Appends a cell over the given point indices.
    pub fn push_cell(&mut self, points: &[u64]) {
        self.connectivity.extend_from_slice(points);
        self.offsets.push(self.connectivity.len() as u64);
    }

    /// A scalar cell array (one value per cell).
    pub fn cell_scalars(&mut self, name: &str, values: impl Into<IOBuffer>) {
        self.cell_data.push(Attribute::scalars(name, 1).with_data(values));
    }

    /// A vector cell array from per-cell (x, y) pairs, stored as (x, y, 0).
    pub fn cell_vectors(&mut self, name: &str, x: &[f64], y: &[f64]) {
        self.cell_data.push(Attribute::vectors(name).with_data(vectors(x, y)));
    }

    /// A tensor cell array from per-cell 2×2 components (`xx`, `xy`, `yx`, `yy`), stored as
    /// 3×3 with a zero z row and column.
    pub fn cell_tensors(&mut self, name: &str, xx: &[f64], xy: &[f64], yx: &[f64], yy: &[f64]) {
        self.cell_data.push(Attribute::tensors(name).with_data(tensors(xx, xy, yx, yy)));
    }

    /// A scalar point array (one value per point).
    pub fn point_scalars(&mut self, name: &str, values: impl Into<IOBuffer>) {
        self.point_data.push(Attribute::scalars(name, 1).with_data(values));
    }

    /// A vector point array from per-point (x, y) pairs, stored as (x, y, 0).
    pub fn point_vectors(&mut self, name: &str, x: &[f64], y: &[f64]) {
        self.point_data.push(Attribute::vectors(name).with_data(vectors(x, y)));
    }

    /// The `vtkio` model of this set.
    fn into_vtk(self) -> Vtk {
        let cells =
            Some(VertexNumbers::XML { connectivity: self.connectivity, offsets: self.offsets });
        let mut piece = PolyDataPiece {
            points: IOBuffer::F64(self.points),
            data: Attributes { point: self.point_data, cell: self.cell_data },
            ..PolyDataPiece::default()
        };
        match self.kind {
            CellKind::Verts => piece.verts = cells,
            CellKind::Lines => piece.lines = cells,
            CellKind::Polys => piece.polys = cells,
        }
        Vtk {
            version: Version::new((1, 0)),
            title: String::new(),
            byte_order: ByteOrder::LittleEndian,
            data: DataSet::PolyData { meta: None, pieces: vec![Piece::Inline(Box::new(piece))] },
            file_path: None,
        }
    }

    /// Encodes the set as a `.vtp` document and writes it atomically to `path`.
    pub fn write(self, path: &Path) -> Result<(), ExportError> {
        let file = self
            .into_vtk()
            .try_into_xml_format(Compressor::None, 0)
            .map_err(|e| ExportError::Vtk { path: path.to_owned(), message: e.to_string() })?;
        write_atomic(path, file.to_string().as_bytes())?;
        Ok(())
    }
}

/// (x, y) pairs as (x, y, 0) triplets.
fn vectors(x: &[f64], y: &[f64]) -> Vec<f64> {
    x.iter().zip(y).flat_map(|(&a, &b)| [a, b, 0.0]).collect()
}

/// 2×2 tensors as 3×3 row-major with a zero z row and column.
fn tensors(xx: &[f64], xy: &[f64], yx: &[f64], yy: &[f64]) -> Vec<f64> {
    (0..xx.len()).flat_map(|k| [xx[k], xy[k], 0.0, yx[k], yy[k], 0.0, 0.0, 0.0, 0.0]).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn export_tensor_layout_is_row_major_with_zero_z() {
        let t = tensors(&[1.0], &[2.0], &[3.0], &[4.0]);
        assert_eq!(t, [1.0, 2.0, 0.0, 3.0, 4.0, 0.0, 0.0, 0.0, 0.0]);
        assert_eq!(vectors(&[1.0, 2.0], &[3.0, 4.0]), [1.0, 3.0, 0.0, 2.0, 4.0, 0.0]);
    }
}
