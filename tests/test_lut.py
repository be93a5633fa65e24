"""Label lookup tables (mtiso.io.lut): the three formats, and one-line errors naming the line."""

import pytest

from mtiso.errors import InputError
from mtiso.io.lut import LabelInfo, read_lut, safe_name

FREESURFER = """\
#$Id: FreeSurferColorLUT.txt $
#No. Label Name:                            R   G   B   A

0   Unknown                                 0   0   0   0
2   Left-Cerebral-White-Matter              245 245 245 0
17  Left-Hippocampus                        220 216 20  0
"""
ITKSNAP = """\
################################################
# ITK-SnAP Label Description File
# IDX   -R-  -G-  -B-  -A--  VIS MSH  LABEL
################################################
    0     0    0    0        0  0  0    "Clear Label"
    1   255    0    0        1  1  1    "Grey matter"
    2     0  255    0      0.5  1  1    "White / matter"
"""


def _write(tmp_path, text, name="lut.txt"):
    path = tmp_path / name
    path.write_text(text)
    return str(path)


def test_freesurfer_table(tmp_path):
    assert read_lut(_write(tmp_path, FREESURFER)) == {
        0: LabelInfo("Unknown", (0, 0, 0)),
        2: LabelInfo("Left-Cerebral-White-Matter", (245, 245, 245)),
        17: LabelInfo("Left-Hippocampus", (220, 216, 20))}


def test_itksnap_label_descriptions(tmp_path):
    assert read_lut(_write(tmp_path, ITKSNAP)) == {
        0: LabelInfo("Clear Label", (0, 0, 0)), 1: LabelInfo("Grey matter", (255, 0, 0)),
        2: LabelInfo("White / matter", (0, 255, 0))}


def test_csv_with_header_and_tsv_without_colours(tmp_path):
    csv = _write(tmp_path, "label,name,r,g,b\n1,grey matter,200,100,100\n2, white ,1,2,3\n",
                 "lut.csv")
    assert read_lut(csv) == {1: LabelInfo("grey matter", (200, 100, 100)),
                             2: LabelInfo("white", (1, 2, 3))}
    tsv = _write(tmp_path, "1\tgrey\n7\tCSF\n", "lut.tsv")
    assert read_lut(tsv) == {1: LabelInfo("grey", None), 7: LabelInfo("CSF", None)}


@pytest.mark.parametrize("text, message", [
    ("", "the lookup table has no labels"),
    ("# only a comment\n", "the lookup table has no labels"),
    ("x Unknown 0 0 0 0\n", "line 1: the label 'x' is not an integer"),
    ("1 a 0 0 0 0\n2 b 0 300 0 0\n", "line 2: colour components must be 0..255, got 0 300 0"),
    ("1 a 0 0 0 0\n1 b 1 1 1 0\n", "line 2: label 1 is given twice"),
    ("1\n", "line 1: expected 'label name r g b a', got '1'"),
    ('1 0 0 0 1 1 1 "open\n', "line 1: an unclosed quote"),
    ('1 0 0 0 1 1 "name"\n', "line 1: expected ITK-SNAP's 'label r g b alpha visible mesh "
                             "\"name\"', got '1 0 0 0 1 1 \"name\"'"),
    ("1,a,2\n", "line 1: expected 'label,name' or 'label,name,r,g,b', got '1,a,2'"),
    ("1,a,red,0,0\n", "line 1: the colour 'red 0 0' is not three integers 0..255"),
])
def test_bad_tables_name_the_line(tmp_path, text, message):
    path = _write(tmp_path, text)
    with pytest.raises(InputError) as caught:
        read_lut(path)
    assert str(caught.value) == f"{path}: {message}"


def test_what_is_not_a_table(tmp_path):
    with pytest.raises(InputError, match="no such lookup table"):
        read_lut(str(tmp_path / "missing.txt"))
    with pytest.raises(InputError, match="the lookup table is not a regular file"):
        read_lut(str(tmp_path))
    binary = tmp_path / "lut.bin"
    binary.write_bytes(b"\xff\xfe\x00bad")
    with pytest.raises(InputError, match="the lookup table is not UTF-8 text"):
        read_lut(str(binary))


def test_safe_names_stay_in_their_folder():
    assert safe_name("White / matter") == "White _ matter"
    assert safe_name("..\\x\n") == ".._x_"
    assert safe_name("") == "_"
