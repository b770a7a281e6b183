//! The names of option enums, in one place: each enum of unit variants
//! declares its canonical names and aliases once, and gets `name()`,
//! `Display` and a `FromStr` that folds case and `_` to `-` and names the
//! option and the accepted names when it fails. The CLI and Python parse
//! through these, so both accept the same names.

/// Declares the names of an enum of unit variants (see the module docs).
///
/// `named_enum!(Type, "option", "what", { Variant => "name" | "alias", ... });`
macro_rules! named_enum {
    ($ty:ident, $param:literal, $what:literal, { $($var:ident => $name:literal $(| $alias:literal)*),+ $(,)? }) => {
        impl $ty {
            /// The canonical name.
            pub fn name(self) -> &'static str {
                match self {
                    $($ty::$var => $name,)+
                }
            }
        }

        impl std::fmt::Display for $ty {
            fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                f.write_str(self.name())
            }
        }

        impl std::str::FromStr for $ty {
            type Err = crate::error::Error;
            fn from_str(s: &str) -> crate::error::Result<Self> {
                let key = s.trim().to_ascii_lowercase().replace('_', "-");
                $(
                    if key == $name $(|| key == $alias)* {
                        return Ok($ty::$var);
                    }
                )+
                Err(crate::error::Error::parameter(
                    $param,
                    format!(
                        "unknown {} {s:?}; expected one of {}",
                        $what,
                        [$($name),+].join(", ")
                    ),
                ))
            }
        }
    };
}
