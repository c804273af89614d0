//! How the network's configuration types are declared: plain serde structs, so that a recipe's `[model]` section
//! (TOML) and an export's `.json` both deserialise into [`crate::M2DepthConfig`] itself, every missing key taking
//! its default and every unknown key rejected with its name (`deny_unknown_fields`).
//!
//! [`settings!`] declares such a struct with its defaults, a `new()` (= `Default`), a `with_<field>` builder per
//! field (as burn's `Config` derive gives) and burn's [`Config`](burn::config::Config) trait (`save`, `load`,
//! `load_binary`). The [`switch`] module is the serde form of an optional part (`Option<T>`): `false` (or JSON
//! `null`) is off, `true` is on with its defaults, a table is on with those settings.

/// Declares a configuration struct: `pub field: Type = default => with_field,` per field (doc comments and
/// `#[serde(...)]` attributes pass through).
#[macro_export]
macro_rules! settings {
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
