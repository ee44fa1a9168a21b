//! The BERT encoder of all-MiniLM-L6-v2 on candle's tensor ops, in place of
//! candle-transformers' `BertModel` (which stays in the tests as the reference), for one
//! reason: every dense layer here goes through `nn::linear`, which sums each product in blocks
//! of at most `nn::GEMM_K_BLOCK` inputs (the attention's products sum over 32 features and the
//! sequence, within one block). The feed-forward output's 1536 inputs otherwise meet
//! gemm's cache-sized blocking (three blocks on a 32 KiB 8-way L1, two on a 48 KiB 12-way one),
//! and the same prompt embedded a few ulps apart on the two — and the affordance net is
//! conditioned on those bits. Otherwise the same ops in the same order as the reference.

use candle_core::{DType, Tensor};
use candle_nn::VarBuilder;

use crate::nn;

/// What the encoder reads of `config.json` (the rest is BERT's fixed shape: absolute
/// positions, GELU with erf, post-LayerNorm).
#[derive(Debug, Clone, serde::Deserialize)]
pub struct Config {
    pub vocab_size: usize,
    pub hidden_size: usize,
    pub num_hidden_layers: usize,
    pub num_attention_heads: usize,
    pub intermediate_size: usize,
    pub max_position_embeddings: usize,
    pub type_vocab_size: usize,
    pub layer_norm_eps: f64,
    #[serde(default = "gelu")]
    pub hidden_act: String,
}

fn gelu() -> String {
    "gelu".into()
}

struct Dense {
    w: Tensor,
    b: Tensor,
}

impl Dense {
    fn load(vb: VarBuilder, out: usize, inp: usize) -> candle_core::Result<Self> {
        Ok(Dense { w: vb.get((out, inp), "weight")?, b: vb.get(out, "bias")? })
    }

    /// `x W^T + b` over the last dimension of a `[B, T, in]` tensor.
    fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        nn::linear(x, &self.w, &self.b)
    }
}

struct Norm {
    gain: Tensor,
    bias: Tensor,
    eps: f32,
}

impl Norm {
    fn load(vb: VarBuilder, size: usize, eps: f64) -> candle_core::Result<Self> {
        Ok(Norm { gain: vb.get(size, "weight")?, bias: vb.get(size, "bias")?, eps: eps as f32 })
    }

    fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        candle_nn::ops::layer_norm(&x.contiguous()?, &self.gain, &self.bias, self.eps)
    }
}

struct Layer {
    query: Dense,
    key: Dense,
    value: Dense,
    attn_out: Dense,
    attn_norm: Norm,
    inter: Dense,
    out: Dense,
    out_norm: Norm,
}

impl Layer {
    fn load(vb: VarBuilder, c: &Config) -> candle_core::Result<Self> {
        let (h, i, eps) = (c.hidden_size, c.intermediate_size, c.layer_norm_eps);
        let att = vb.pp("attention");
        Ok(Layer {
            query: Dense::load(att.pp("self").pp("query"), h, h)?,
            key: Dense::load(att.pp("self").pp("key"), h, h)?,
            value: Dense::load(att.pp("self").pp("value"), h, h)?,
            attn_out: Dense::load(att.pp("output").pp("dense"), h, h)?,
            attn_norm: Norm::load(att.pp("output").pp("LayerNorm"), h, eps)?,
            inter: Dense::load(vb.pp("intermediate").pp("dense"), i, h)?,
            out: Dense::load(vb.pp("output").pp("dense"), h, i)?,
            out_norm: Norm::load(vb.pp("output").pp("LayerNorm"), h, eps)?,
        })
    }

    /// One post-LayerNorm block; `mask` is additive, `[B, 1, 1, T]`.
    fn forward(&self, x: &Tensor, mask: &Tensor, heads: usize) -> candle_core::Result<Tensor> {
        let (b, t, h) = x.dims3()?;
        let d = h / heads;
        let split = |y: Tensor| y.reshape((b, t, heads, d))?.transpose(1, 2)?.contiguous();
        let (q, k, v) = (split(self.query.forward(x)?)?, split(self.key.forward(x)?)?, split(self.value.forward(x)?)?);
        // Inner dimensions: the head's 32 features, then the sequence (a prompt's few tokens).
        let scores = (q.matmul(&k.t()?)? / (d as f64).sqrt())?.broadcast_add(mask)?;
        // The unfused softmax, as candle-transformers' BERT computes it (the same bits).
        let probs = candle_nn::ops::softmax(&scores, candle_core::D::Minus1)?;
        let ctx = probs.matmul(&v)?.transpose(1, 2)?.contiguous()?.reshape((b, t, h))?;
        let a = self.attn_norm.forward(&(self.attn_out.forward(&ctx)? + x)?)?;
        let i = self.inter.forward(&a)?.gelu_erf()?;
        self.out_norm.forward(&(self.out.forward(&i)? + a)?)
    }
}

pub struct Bert {
    word: Tensor,
    position: Tensor,
    token_type: Tensor,
    norm: Norm,
    layers: Vec<Layer>,
    heads: usize,
    max_len: usize,
}

impl Bert {
    /// The weights under a Hugging Face BERT checkpoint's names; a missing or misshapen tensor
    /// is an error naming it.
    pub fn load(vb: VarBuilder, c: &Config) -> candle_core::Result<Self> {
        if c.hidden_act != "gelu" {
            candle_core::bail!("hidden_act '{}' is not supported (only BERT's exact 'gelu')", c.hidden_act);
        }
        if c.num_attention_heads == 0 || c.hidden_size % c.num_attention_heads != 0 {
            candle_core::bail!("hidden_size {} does not split into {} heads", c.hidden_size, c.num_attention_heads);
        }
        let e = vb.pp("embeddings");
        let h = c.hidden_size;
        let layers = (0..c.num_hidden_layers).map(|i| Layer::load(vb.pp("encoder").pp("layer").pp(i), c)).collect::<candle_core::Result<_>>()?;
        Ok(Bert {
            word: e.pp("word_embeddings").get((c.vocab_size, h), "weight")?,
            position: e.pp("position_embeddings").get((c.max_position_embeddings, h), "weight")?,
            token_type: e.pp("token_type_embeddings").get((c.type_vocab_size, h), "weight")?,
            norm: Norm::load(e.pp("LayerNorm"), h, c.layer_norm_eps)?,
            layers,
            heads: c.num_attention_heads,
            max_len: c.max_position_embeddings,
        })
    }

    /// The last layer's hidden states `[B, T, H]` for token ids `[B, T]` (segment 0) and a
    /// 0/1 attention mask `[B, T]`.
    pub fn forward(&self, ids: &Tensor, mask: &Tensor) -> candle_core::Result<Tensor> {
        let (b, t) = ids.dims2()?;
        if t > self.max_len {
            candle_core::bail!("{t} tokens, more than the {} positions the encoder has", self.max_len);
        }
        let words = self.word.index_select(&ids.flatten_all()?, 0)?.reshape((b, t, ()))?;
        let x = words.broadcast_add(&self.token_type.narrow(0, 0, 1)?)?.broadcast_add(&self.position.narrow(0, 0, t)?)?;
        let mut x = self.norm.forward(&x)?;
        // Padding gets the lowest finite score, as the reference implementations do.
        let m = mask.to_dtype(DType::F32)?.reshape((b, 1, 1, t))?;
        let additive = ((1.0 - m)? * f64::from(f32::MIN))?;
        for layer in &self.layers {
            x = layer.forward(&x, &additive, self.heads)?;
        }
        Ok(x)
    }
}
