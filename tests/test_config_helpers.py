"""dkpmv.configs: the config helpers every layer shares."""


def test_mutable_schema_copies_fields_of_a_frozen_config():
    import dataclasses

    from dkpmv.configs import mutable_schema

    @dataclasses.dataclass(frozen=True)
    class Frozen:
        a: int = 1
        b: list = dataclasses.field(default_factory=lambda: [2])

    node = mutable_schema(Frozen, "FrozenNode", defaults={"a": 5},
                          extra=[("name", str, dataclasses.field(default="x"))])
    value = node()
    assert [f.name for f in dataclasses.fields(node)] == ["name", "a", "b"]
    assert (value.name, value.a, value.b) == ("x", 5, [2])
    value.a = 7  # mutable, unlike Frozen
    assert node.__module__ == Frozen.__module__ and "Frozen" in node.__doc__
