//! The wire layout as data: every type's fields with their offsets and sizes, every enum's wire
//! values, and the fingerprint of both that clients compare ([`protocol_hash`]).
//!
//! The types and enums are declared through `wire_struct!` and `wire_enum!`, so the table a
//! test compares with `PROTOCOL.md` is generated from the very definitions, never kept by hand.

/// One field of a wire type.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FieldLayout {
    /// The field's name.
    pub name: &'static str,
    /// Its byte offset from the start of the type.
    pub offset: usize,
    /// Its size in bytes.
    pub size: usize,
    /// Its Rust type as written (`u64`, `[f64; 3]`, `LastApplied`, …).
    pub ty: &'static str,
}

/// The layout of one `#[repr(C)]` wire type.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TypeLayout {
    /// The Rust name.
    pub name: &'static str,
    /// The iceoryx2 type name every side must use.
    pub type_name: &'static str,
    /// `size_of`.
    pub size: usize,
    /// `align_of`.
    pub align: usize,
    /// The fields in declaration (= offset) order.
    pub fields: Vec<FieldLayout>,
}

/// The wire values of one enum.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct EnumTable {
    /// The Rust name.
    pub name: &'static str,
    /// (value, name, meaning) of every variant, in value order.
    pub values: Vec<(u32, &'static str, &'static str)>,
}

/// A wire type declared with `wire_struct!`.
pub trait WireType {
    /// Its layout.
    fn layout() -> TypeLayout;
}

/// A u32 on the wire that is not a value of the enum it encodes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("unknown {what} {value}; valid values: {valid}")]
pub struct UnknownValue {
    /// What the field encodes (`control request kind`, `timeout policy`, …).
    pub what: &'static str,
    /// The value received.
    pub value: u32,
    /// The valid values with their names, for the message.
    pub valid: &'static str,
}

/// Declares a `#[repr(C)]` [`ZeroCopySend`](iceoryx2::prelude::ZeroCopySend) wire struct with
/// its iceoryx2 type name, and its [`WireType`] layout from the same tokens.
macro_rules! wire_struct {
    (
        $type_name:literal,
        $(#[$meta:meta])*
        pub struct $name:ident {
            $( $(#[$fmeta:meta])* pub $field:ident : $fty:ty ),* $(,)?
        }
    ) => {
        $(#[$meta])*
        #[derive(Clone, Copy, PartialEq, ZeroCopySend)]
        #[type_name($type_name)]
        #[repr(C)]
        pub struct $name {
            $( $(#[$fmeta])* pub $field: $fty ),*
        }

        impl $crate::layout::WireType for $name {
            fn layout() -> $crate::layout::TypeLayout {
                $crate::layout::TypeLayout {
                    name: stringify!($name),
                    type_name: $type_name,
                    size: core::mem::size_of::<$name>(),
                    align: core::mem::align_of::<$name>(),
                    fields: vec![$($crate::layout::FieldLayout {
                        name: stringify!($field),
                        offset: core::mem::offset_of!($name, $field),
                        size: core::mem::size_of::<$fty>(),
                        ty: stringify!($fty),
                    }),*],
                }
            }
        }
    };
}

/// Declares a `#[repr(u32)]` wire enum from one table: each variant's value, its name (as on
/// command lines and in journals) and its meaning (the text shown to people). Generates
/// `TryFrom<u32>` (the one decoder of the wire value), `From<Self> for u32`, `ALL`, `name`,
/// `text`, `from_name`, `Display` (the name) and the [`EnumTable`].
macro_rules! wire_enum {
    (
        $(#[$meta:meta])*
        pub enum $name:ident ($what:literal) {
            $( $(#[$vmeta:meta])* $var:ident = $val:literal => $vname:literal, $text:literal ),+ $(,)?
        }
    ) => {
        $(#[$meta])*
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
        #[repr(u32)]
        pub enum $name {
            $( $(#[$vmeta])* $var = $val ),+
        }

        impl $name {
            /// Every variant, in value order.
            pub const ALL: &'static [$name] = &[$($name::$var),+];
            const VALID: &'static str = concat!($(stringify!($val), " ", $vname, ", "),+);

            /// The name used on command lines, in journals and in `PROTOCOL.md`.
            pub fn name(self) -> &'static str {
                match self { $($name::$var => $vname),+ }
            }

            /// What it means, for people.
            pub fn text(self) -> &'static str {
                match self { $($name::$var => $text),+ }
            }

            /// From its name.
            pub fn from_name(s: &str) -> Option<Self> {
                Self::ALL.iter().copied().find(|v| v.name() == s)
            }

            /// The wire values of this enum.
            pub fn table() -> $crate::layout::EnumTable {
                $crate::layout::EnumTable {
                    name: stringify!($name),
                    values: vec![$(($val, $vname, $text)),+],
                }
            }
        }

        impl TryFrom<u32> for $name {
            type Error = $crate::layout::UnknownValue;
            fn try_from(v: u32) -> Result<Self, Self::Error> {
                match v {
                    $($val => Ok($name::$var),)+
                    _ => Err($crate::layout::UnknownValue {
                        what: $what,
                        value: v,
                        valid: Self::VALID.trim_end_matches(", "),
                    }),
                }
            }
        }

        impl From<$name> for u32 {
            fn from(v: $name) -> u32 {
                v as u32
            }
        }

        impl core::fmt::Display for $name {
            fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
                f.write_str(self.name())
            }
        }
    };
}

pub(crate) use {wire_enum, wire_struct};

/// Every wire type, in the order `PROTOCOL.md` lists them.
pub fn types() -> Vec<TypeLayout> {
    use crate::*;
    vec![
        AgentState::layout(),
        LastApplied::layout(),
        SnapshotHeader::layout(),
        TargetCommand::layout(),
        CommandAck::layout(),
        ControlRequest::layout(),
        RunInfo::layout(),
        RunStatus::layout(),
        ControlResponse::layout(),
        Summary::layout(),
        RelayTag::layout(),
    ]
}

/// Every wire enum, in the order `PROTOCOL.md` lists them.
pub fn enums() -> Vec<EnumTable> {
    use crate::*;
    vec![
        CommandKind::table(),
        AckStatus::table(),
        ControlKind::table(),
        RefusalCode::table(),
        TimeoutPolicy::table(),
        PaceKind::table(),
        RunState::table(),
        JournalState::table(),
        WhenEmpty::table(),
        ModelKind::table(),
        LawKind::table(),
        CooperationKind::table(),
        TargetLawKind::table(),
        Flag::table(),
    ]
}

/// The canonical text of the layout that [`protocol_hash`] fingerprints: the schema version,
/// then per type `name type_name size align` and per field `name offset size type`, then per
/// enum `name` and per value `value name`, one item per line.
pub fn canonical_layout() -> String {
    use std::fmt::Write;
    let mut s = format!("schema {}\n", crate::SCHEMA_VERSION);
    for t in types() {
        let _ = writeln!(s, "type {} {} {} {}", t.name, t.type_name, t.size, t.align);
        for f in &t.fields {
            let _ = writeln!(s, "  field {} {} {} {}", f.name, f.offset, f.size, f.ty);
        }
    }
    for e in enums() {
        let _ = writeln!(s, "enum {}", e.name);
        for (v, name, _) in &e.values {
            let _ = writeln!(s, "  value {v} {name}");
        }
    }
    s
}

/// A fingerprint of the whole wire layout (every type's size, alignment, field names, offsets and
/// types, every enum's values and names, and [`SCHEMA_VERSION`](crate::SCHEMA_VERSION)): 64-bit
/// FNV-1a of [`canonical_layout`]. Clients refuse a server whose hash differs, so a reordered
/// field or a renumbered code fails the compatibility check, not a later decode.
pub fn protocol_hash() -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in canonical_layout().bytes() {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_type_is_covered_without_holes() {
        // Explicit padding is part of the contract: the fields must tile the type exactly, so a
        // field left out of a declaration (or implicit padding) shows up here.
        for t in types() {
            let mut end = 0;
            for f in &t.fields {
                assert_eq!(f.offset, end, "{}.{} starts at {}, expected {end} (a hole)", t.name, f.name, f.offset);
                end = f.offset + f.size;
            }
            assert_eq!(end, t.size, "{}: fields end at {end}, the type has {} bytes", t.name, t.size);
            assert_eq!(t.size % t.align, 0);
        }
    }

    #[test]
    fn enum_values_are_distinct_and_decode_back() {
        for e in enums() {
            for (i, (v, name, _)) in e.values.iter().enumerate() {
                assert!(e.values[..i].iter().all(|(w, n, _)| w != v && n != name), "{}: {v} {name} repeats", e.name);
            }
        }
        for k in crate::ControlKind::ALL {
            assert_eq!(crate::ControlKind::try_from(*k as u32), Ok(*k));
            assert_eq!(crate::ControlKind::from_name(k.name()), Some(*k));
        }
        let err = crate::TimeoutPolicy::try_from(9).unwrap_err();
        assert_eq!(err.to_string(), "unknown timeout policy 9; valid values: 0 hold, 1 pause, 2 evict, 3 abort");
    }

    #[test]
    fn the_hash_sees_offsets_and_codes_not_only_sizes() {
        let text = canonical_layout();
        assert!(text.contains("field step 8 8 u64"), "offsets are part of the fingerprint");
        assert!(text.contains("value 9 stale-seq"), "enum codes are part of the fingerprint");
    }
}
