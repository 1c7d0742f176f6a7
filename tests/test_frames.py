import io

import pytest

from clsway.frames import Progress, parse_frames


@pytest.mark.parametrize("text, frames", [
    ("7", [7]),
    ("1-5", [1, 2, 3, 4, 5]),
    ("1-10x3", [1, 4, 7, 10]),
    ("1-3,10,20-24x2", [1, 2, 3, 10, 20, 22, 24]),
    (" 5 , 1-2 ", [1, 2, 5]),
    ("3,3,1-3", [1, 2, 3]),
    (12, [12]),
])
def test_ranges(text, frames):
    assert parse_frames(text) == frames


@pytest.mark.parametrize("text, problem", [
    ("", "non-empty"),
    ("abc", "not of the form"),
    ("1-", "not of the form"),
    ("5-1", "ends before it starts"),
    ("1-10x0", "step 0"),
    ("1,,2", "not of the form"),
    ("-3", "not of the form"),
    ("1.5", "not of the form"),
    ("1-10y2", "not of the form"),
])
def test_bad_ranges_say_why(text, problem):
    with pytest.raises(ValueError, match=problem):
        parse_frames(text)


def test_plain_progress_lines_when_not_a_terminal():
    out = io.StringIO()
    bar = Progress(4, stream=out)
    for _ in range(4):
        bar.update()
    bar.close()
    lines = out.getvalue().splitlines()
    assert [line.split()[1] for line in lines] == ["25%", "50%", "75%", "100%"]
    assert all(line.startswith("Progress: ") for line in lines)
