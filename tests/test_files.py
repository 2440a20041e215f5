"""The one JSON reader of the files users and other tools hand recon: what each bad file gets."""

from __future__ import annotations

import pytest

from recon.core import DataError, read_json


def test_a_json_file_of_the_expected_kind_is_read(tmp_path):
    (tmp_path / "a.json").write_text('{"k": [1, 2]}')
    (tmp_path / "b.json").write_text("[1, 2]")
    assert read_json(tmp_path / "a.json") == {"k": [1, 2]}
    assert read_json(tmp_path / "b.json", list, "a list") == [1, 2]


@pytest.mark.parametrize(
    "content, message",
    [
        (None, r"sample 7: .*absent.json does not exist; expected a JSON object"),
        (b"{\"k\": ", r"sample 7: .*absent.json is not valid JSON \(Expecting value: line 1 column 7 "),
        (b"\xff\xfe", r"sample 7: .*absent.json is not valid JSON \(.*codec can't decode"),
        (b"[1]", r"sample 7: .*absent.json holds a list; expected a JSON object"),
    ],
)
def test_a_bad_file_is_refused_naming_it_and_what_was_wrong(tmp_path, content, message):
    path = tmp_path / "absent.json"
    if content is not None:
        path.write_bytes(content)
    with pytest.raises(DataError, match=message):
        read_json(path, label="sample 7: ")


def test_an_unreadable_path_and_a_missing_files_own_message(tmp_path):
    with pytest.raises(DataError, match=r"cannot read .*: Is a directory"):
        read_json(tmp_path)
    with pytest.raises(DataError, match=r"^taxonomy file .*x.json is missing; expected Pix2Vox's ShapeNet.json$"):
        read_json(tmp_path / "x.json", missing=f"{tmp_path / 'x.json'} is missing; expected Pix2Vox's ShapeNet.json",
                  label="taxonomy file ")
