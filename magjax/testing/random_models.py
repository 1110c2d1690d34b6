"""Random-initialised HuBERT, CLAP and fastText models built from configs and saved to disk.

For tests (``size="tiny"``) and benchmarks (``size="base"``: the real architectures' sizes, random
weights). The code under test loads them by path exactly as it loads real checkpoints; nothing is
downloaded. Never use these models for real features.
"""

from __future__ import annotations

import pathlib

import numpy as np

from magjax.core.conventions import SAMPLE_RATE


def make_random_hubert(directory: pathlib.Path, *, normalize: bool = True, size: str = "tiny") -> pathlib.Path:
    """HuBERT: ``tiny`` (hidden 32, 2 layers) or ``base`` (hubert-base-ls960's 94.4 M-parameter shape)."""
    import torch
    import transformers

    torch.manual_seed(0)
    if size == "base":
        config = transformers.HubertConfig()
    else:
        config = transformers.HubertConfig(
            hidden_size=32, num_hidden_layers=2, num_attention_heads=2, intermediate_size=37,
            conv_dim=(16,) * 7, num_conv_pos_embeddings=16, num_conv_pos_embedding_groups=2,
        )
    model = transformers.HubertModel(config).eval()
    out = pathlib.Path(directory)
    model.save_pretrained(out)
    transformers.Wav2Vec2FeatureExtractor(do_normalize=normalize, sampling_rate=SAMPLE_RATE).save_pretrained(out)
    return out


def make_random_clap(directory: pathlib.Path, corpus_text: list[str], *, size: str = "tiny") -> pathlib.Path:
    """CLAP: ``tiny`` (hidden 32, projection 16) or ``base`` (transformers' default ClapConfig, 153.5 M)."""
    import torch
    import transformers
    from tokenizers import ByteLevelBPETokenizer, processors

    torch.manual_seed(0)
    out = pathlib.Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    bpe = ByteLevelBPETokenizer()
    bpe.train_from_iterator(corpus_text, vocab_size=300, min_frequency=1,
                            special_tokens=["<s>", "<pad>", "</s>", "<unk>", "<mask>"])
    bpe._tokenizer.post_processor = processors.RobertaProcessing(("</s>", bpe.token_to_id("</s>")), ("<s>", bpe.token_to_id("<s>")))
    tokenizer = transformers.RobertaTokenizerFast(tokenizer_object=bpe._tokenizer, bos_token="<s>", eos_token="</s>",
                                                  pad_token="<pad>", unk_token="<unk>", mask_token="<mask>")
    config = transformers.ClapConfig(text_config=dict(vocab_size=300)) if size == "base" else transformers.ClapConfig(
        text_config=dict(vocab_size=300, hidden_size=32, num_hidden_layers=1, num_attention_heads=2,
                         intermediate_size=37, max_position_embeddings=80),
        audio_config=dict(hidden_size=32, patch_embeds_hidden_size=16, depths=[1, 1], num_attention_heads=[2, 2],
                          window_size=4, spec_size=256, num_mel_bins=64, enable_fusion=False),
        projection_dim=16,
    )
    transformers.ClapModel(config).eval().save_pretrained(out)
    extractor = transformers.ClapFeatureExtractor(feature_size=64, sampling_rate=48000, hop_length=480, max_length_s=10)
    transformers.ClapProcessor(feature_extractor=extractor, tokenizer=tokenizer).save_pretrained(out)
    return out


def make_random_fasttext(path: pathlib.Path, corpus_text: list[str], dim: int = 16) -> pathlib.Path:
    """Train a tiny fastText model (``dim``-d, 2 epochs) on ``corpus_text`` and save it at ``path``: word vectors with
    no download."""
    import fasttext

    text = pathlib.Path(str(path) + ".txt")
    text.write_text("\n".join(corpus_text))
    model = fasttext.train_unsupervised(str(text), dim=dim, bucket=20000, minCount=1, epoch=2, verbose=0, thread=1)
    model.save_model(str(path))
    return pathlib.Path(path)


def write_vec(path: pathlib.Path, words: list[str], dim: int = 8, seed: int = 0) -> pathlib.Path:
    """A word2vec-format text file of random ``dim``-d vectors for ``words`` at ``path``."""
    rng = np.random.default_rng(seed)
    lines = [f"{len(words)} {dim}"] + [w + " " + " ".join(f"{v:.5f}" for v in rng.normal(size=dim)) for w in words]
    pathlib.Path(path).write_text("\n".join(lines) + "\n")
    return pathlib.Path(path)
