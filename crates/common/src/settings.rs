//! How every configuration type of the workspace is declared — the network's (`model::M2DepthConfig` and its parts,
//! the builders of its layers), the recipe's (the trainer's `TrainConfig` and its sections) and the data's
//! (`data::DatasetConfig`, the synthetic generator's): one macro, [`settings!`](crate::settings), that declares a
//! plain struct with its defaults, a `with_<field>` builder per field, burn's `Config` trait (`save`, `load`,
//! `load_binary`) and serde. A recipe's section (TOML) and an export's `.json` deserialise into these types
//! themselves: every missing key takes its default, a missing key without one is an error naming it (`missing
//! field`), every unknown key is rejected with its name (`deny_unknown_fields`).
//!
//! The [`switch`] module is the serde form of an optional part (`Option<T>`): `false` (or JSON `null`) is off,
//! `true` is on with its defaults, a table is on with those settings.
//!
//! The macro's expansion names `serde` and `burn`: a crate that declares settings depends on both (this crate
//! itself needs neither burn nor a declaration).

/// Declares a configuration struct: `pub field: Type = default => with_field,` per field, or `pub field: Type =>
/// with_field,` for a field without a default (doc comments and `#[serde(...)]` attributes pass through; write no
/// `#[serde(default ...)]`: the default is the `= expr`).
///
/// Every field with a default: `Default`, `new()` (= `Default`), serde with the defaults filling missing keys.
/// Some without: `new(those fields, in order)`, and a missing one is serde's `missing field` error; a type that
/// writes its own `new` (another signature) starts the body with `own_new;`.
///
/// ```
/// common::settings! {
/// /// A layer's shape.
/// pub struct LayerConfig {
///     /// Input channels (no default).
///     pub channels: usize => with_channels,
///     /// Kernel size.
///     pub kernel: usize = 3 => with_kernel,
/// }
/// }
/// let layer = LayerConfig::new(8).with_kernel(5);
/// assert_eq!((layer.channels, layer.kernel), (8, 5));
/// let read: LayerConfig = serde_json::from_str(r#"{"channels": 4}"#).unwrap();
/// assert_eq!(read, LayerConfig::new(4));
/// let missing = serde_json::from_str::<LayerConfig>("{}").unwrap_err().to_string();
/// assert!(missing.contains("missing field `channels`"), "{missing}");
/// let unknown = serde_json::from_str::<LayerConfig>(r#"{"channels": 4, "kernal": 3}"#).unwrap_err().to_string();
/// assert!(unknown.contains("unknown field `kernal`"), "{unknown}");
/// ```
#[macro_export]
macro_rules! settings {
    // `new(required fields)`: the fields without a default become its parameters, in order.
    (@new [$($params:tt)*] [$($inits:tt)*]) => {
        /// The defaults, with the fields that have none as given.
        #[allow(clippy::too_many_arguments)]
        pub fn new($($params)*) -> Self {
            Self { $($inits)* }
        }
    };
    (@new [$($params:tt)*] [$($inits:tt)*] $field:ident : $ty:ty = $default:expr ; $($rest:tt)*) => {
        $crate::settings!(@new [$($params)*] [$($inits)* $field: $default,] $($rest)*);
    };
    (@new [$($params:tt)*] [$($inits:tt)*] $field:ident : $ty:ty ; $($rest:tt)*) => {
        $crate::settings!(@new [$($params)* $field: $ty,] [$($inits)* $field,] $($rest)*);
    };
    // A missing key: its default, or serde's `missing field` error.
    (@missing $error:ty, $field:ident, $default:expr) => {
        $default
    };
    (@missing $error:ty, $field:ident,) => {
        return Err(<$error as serde::de::Error>::missing_field(stringify!($field)))
    };
    // The setter and the trait impls both forms share.
    (@common $name:ident { $($field:ident : $ty:ty => $with:ident),* }) => {
        impl $name {
            $(
                #[doc = concat!("Sets `", stringify!($field), "`.")]
                pub fn $with(mut self, $field: $ty) -> Self {
                    self.$field = $field;
                    self
                }
            )*
        }

        impl burn::config::Config for $name {}

        impl std::fmt::Display for $name {
            fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                f.write_str(&burn::config::config_to_json(self))
            }
        }
    };
    // Every field with a default.
    (
        $(#[$meta:meta])*
        pub struct $name:ident {
            $(
                $(#[$field_meta:meta])*
                pub $field:ident : $ty:ty = $default:expr => $with:ident
            ),* $(,)?
        }
    ) => {
        $(#[$meta])*
        #[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
        #[serde(deny_unknown_fields, default)]
        pub struct $name {
            $(
                $(#[$field_meta])*
                pub $field: $ty,
            )*
        }

        impl Default for $name {
            fn default() -> Self {
                Self { $($field: $default),* }
            }
        }

        impl $name {
            /// The defaults (= `Default::default()`).
            pub fn new() -> Self {
                Self::default()
            }
        }

        $crate::settings!(@common $name { $($field : $ty => $with),* });
    };
    // Some fields without a default; `$new` says whether the macro writes `new` (`new`) or the type does
    // (`own_new`).
    (@required $new:ident
        $(#[$meta:meta])*
        pub struct $name:ident {
            $(
                $(#[$field_meta:meta])*
                pub $field:ident : $ty:ty $(= $default:expr)? => $with:ident
            ),* $(,)?
        }
    ) => {
        $(#[$meta])*
        #[derive(Clone, Debug, PartialEq, serde::Serialize)]
        #[serde(deny_unknown_fields)]
        pub struct $name {
            $(
                $(#[$field_meta])*
                pub $field: $ty,
            )*
        }

        impl<'de> serde::Deserialize<'de> for $name {
            fn deserialize<D: serde::Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
                // Every key optional here (unknown ones refused); a missing one takes its default or is an error.
                #[derive(serde::Deserialize)]
                #[serde(deny_unknown_fields)]
                struct Present {
                    $(
                        $(#[$field_meta])*
                        #[serde(default)]
                        $field: Option<$ty>,
                    )*
                }
                let present = <Present as serde::Deserialize>::deserialize(deserializer)?;
                Ok(Self {
                    $(
                        $field: match present.$field {
                            Some(value) => value,
                            None => $crate::settings!(@missing D::Error, $field, $($default)?),
                        },
                    )*
                })
            }
        }

        $crate::settings!(@constructor $new $name $($field : $ty $(= $default)? ;)*);

        $crate::settings!(@common $name { $($field : $ty => $with),* });
    };
    (@constructor new $name:ident $($fields:tt)*) => {
        impl $name {
            $crate::settings!(@new [] [] $($fields)*);
        }
    };
    (@constructor own_new $name:ident $($fields:tt)*) => {};
    // A type with its own `new` (a signature of its own, such as `impl Into<PathBuf>`).
    (own_new; $($body:tt)*) => {
        $crate::settings!(@required own_new $($body)*);
    };
    (@$($internal:tt)*) => {
        compile_error!("settings!: unknown internal rule");
    };
    ($($body:tt)*) => {
        $crate::settings!(@required new $($body)*);
    };
}

/// Serde form of an optional part `Option<T>`: `false` / `null` = `None`, `true` = `Some(T::default())`, a map =
/// `Some(T)` (its unknown keys rejected by `T`). `None` serialises as `false` (TOML has no null; a missing key
/// would read back as the default).
pub mod switch {
    use serde::de::{self, Deserializer, MapAccess, Visitor};
    use serde::{Deserialize, Serialize, Serializer};
    use std::marker::PhantomData;

    /// Serialises `None` as `false`, `Some(t)` as `t`.
    pub fn serialize<T: Serialize, S: Serializer>(value: &Option<T>, serializer: S) -> Result<S::Ok, S::Error> {
        match value {
            None => serializer.serialize_bool(false),
            Some(t) => t.serialize(serializer),
        }
    }

    /// Reads `false`, `true`, `null` or a map.
    pub fn deserialize<'de, T, D>(deserializer: D) -> Result<Option<T>, D::Error>
    where
        T: Deserialize<'de> + Default,
        D: Deserializer<'de>,
    {
        struct Switch<T>(PhantomData<T>);
        impl<'de, T: Deserialize<'de> + Default> Visitor<'de> for Switch<T> {
            type Value = Option<T>;
            fn expecting(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                f.write_str("`false` (off), `true` (on, the defaults) or a table of settings")
            }
            fn visit_bool<E: de::Error>(self, on: bool) -> Result<Self::Value, E> {
                Ok(on.then(T::default))
            }
            fn visit_unit<E: de::Error>(self) -> Result<Self::Value, E> {
                Ok(None)
            }
            fn visit_none<E: de::Error>(self) -> Result<Self::Value, E> {
                Ok(None)
            }
            fn visit_some<D2: Deserializer<'de>>(self, d: D2) -> Result<Self::Value, D2::Error> {
                d.deserialize_any(self)
            }
            fn visit_map<A: MapAccess<'de>>(self, map: A) -> Result<Self::Value, A::Error> {
                T::deserialize(de::value::MapAccessDeserializer::new(map)).map(Some)
            }
        }
        deserializer.deserialize_any(Switch(PhantomData))
    }
}
