import pytest

from magjax.core.errors import DataError
from magjax.readers.textgrid import WordInterval, read_word_intervals, write_word_intervals

# As Praat writes them (MFA output has the same structure, with "words" and "phones" tiers).
LONG = '''File type = "ooTextFile"
Object class = "TextGrid"

xmin = 0
xmax = 2.5
tiers? <exists>
size = 2
item []:
    item [1]:
        class = "IntervalTier"
        name = "words"
        xmin = 0
        xmax = 2.5
        intervals: size = 4
        intervals [1]:
            xmin = 0
            xmax = 0.41
            text = ""
        intervals [2]:
            xmin = 0.41
            xmax = 0.9
            text = "hello"
        intervals [3]:
            xmin = 0.9
            xmax = 1.52
            text = "world"
        intervals [4]:
            xmin = 1.52
            xmax = 2.5
            text = ""
    item [2]:
        class = "IntervalTier"
        name = "phones"
        xmin = 0
        xmax = 2.5
        intervals: size = 1
        intervals [1]:
            xmin = 0
            xmax = 2.5
            text = "HH"
'''

SHORT = '''File type = "ooTextFile"
Object class = "TextGrid"

0
2.5
<exists>
1
"IntervalTier"
"Word"
0
2.5
3
0
0.41
""
0.41
0.9
"hello"
0.9
2.5
"world"
'''


def test_long_format_word_tier(tmp_path):
    p = tmp_path / "a.TextGrid"
    p.write_text(LONG)
    words = read_word_intervals(p)
    assert words == (WordInterval(0.0, 0.41, ""), WordInterval(0.41, 0.9, "hello"),
                     WordInterval(0.9, 1.52, "world"), WordInterval(1.52, 2.5, ""))
    assert read_word_intervals(p, tier="phones")[0].word == "HH"


def test_short_format_first_tier(tmp_path):
    p = tmp_path / "b.TextGrid"
    p.write_text(SHORT)
    words = read_word_intervals(p)
    assert [w.word for w in words] == ["", "hello", "world"] and words[-1].end == 2.5


def test_write_read_round_trip_both_formats(tmp_path):
    iv = [WordInterval(0.2, 0.6, "big"), WordInterval(0.6, 1.1, "problem")]
    for fmt in ("long_textgrid", "short_textgrid"):
        p = tmp_path / f"{fmt}.TextGrid"
        write_word_intervals(p, iv, 3.0, fmt=fmt)
        words = read_word_intervals(p)
        assert [w for w in words if w.word] == iv
        assert words[0] == WordInterval(0.0, 0.2, "") and words[-1] == WordInterval(1.1, 3.0, "")


def test_errors(tmp_path):
    with pytest.raises(DataError, match="TextGrid not found"):
        read_word_intervals(tmp_path / "none.TextGrid")
    p = tmp_path / "bad.TextGrid"
    p.write_text("this is not a textgrid")
    with pytest.raises(DataError, match="malformed TextGrid"):
        read_word_intervals(p)
    p.write_text(LONG)
    with pytest.raises(DataError, match="no tier named 'syllables'"):
        read_word_intervals(p, tier="syllables")
