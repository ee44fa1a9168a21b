//! How a scene looks, as scene files describe it and the renderer draws it: surface
//! materials with procedural patterns, and directional lights. Plain data shared by `config`
//! (which parses it), `render` (which draws it) and `sim` (which assigns it).

use serde::{Deserialize, Serialize};

/// Procedural surface patterns, evaluated in world coordinates (`scale` = cycles per metre).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Pattern {
    #[default]
    Solid,
    Checker,
    Stripes,
    Noise,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Material {
    pub color: [f32; 3],
    #[serde(default)]
    pub pattern: Pattern,
    /// Second colour of the pattern.
    #[serde(default)]
    pub color2: [f32; 3],
    #[serde(default = "default_scale")]
    pub scale: f32,
    #[serde(default = "default_specular")]
    pub specular: f32,
    #[serde(default = "default_shininess")]
    pub shininess: f32,
}

fn default_scale() -> f32 {
    10.0
}
fn default_specular() -> f32 {
    0.15
}
fn default_shininess() -> f32 {
    24.0
}

impl Material {
    pub fn solid(color: [f32; 3]) -> Self {
        Material { color, pattern: Pattern::Solid, color2: color, scale: default_scale(), specular: default_specular(), shininess: default_shininess() }
    }
}

/// Directional light; `direction` is where the light travels (towards the scene).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Light {
    pub direction: [f32; 3],
    #[serde(default = "white")]
    pub color: [f32; 3],
    pub intensity: f32,
}

fn white() -> [f32; 3] {
    [1.0, 1.0, 1.0]
}


pub const MAX_LIGHTS: usize = 4;
