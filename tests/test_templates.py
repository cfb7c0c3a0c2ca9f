"""The C shipped as package data and its placeholders."""

from __future__ import annotations

import re

import pytest
from swarmshape.codegen import CodegenError
from swarmshape.codegen.export import TEMPLATES
from swarmshape.codegen.templates import package_c, render


def test_render_fills_every_placeholder():
    assert render("#define SS_N @n@\nint a[@n@]; /* @who@ */", n=3, who="x") == "#define SS_N 3\nint a[3]; /* x */"


def test_render_refuses_a_missing_or_an_unused_value():
    with pytest.raises(CodegenError, match=r"expected values for \['n'\], got \[\]"):
        render("@n@")
    with pytest.raises(CodegenError, match=r"expected values for \[\], got \['n'\]"):
        render("int x;", n=1)


@pytest.mark.parametrize("name", TEMPLATES)
def test_templates_are_plain_c_with_named_placeholders(name):
    """No Python format braces: every '{' is C's (or a CMake variable's, ``${name}``)."""
    text = package_c("swarmshape.codegen", name)
    assert "{{" not in text and "}}" not in text
    assert not re.search(r"(?<!\$)\{[a-z_]+(![rs])?(:[a-z]+)?\}", text)
    assert re.findall(r"@([A-Za-z_]\w*)@", text)
