"""Reading TOML tables into frozen dataclasses with strict, named errors."""
import tomllib
from pathlib import Path


class ConfigError(ValueError):
    """Bad configuration: the message names the file, the key and what was expected."""


def read_toml(path):
    path = Path(path)
    try:
        return tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such file") from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{path}: not valid TOML: {e}") from None


def take(table, spec, where):
    """Check `table` against spec {key: (type, default or REQUIRED)}; returns a full dict.

    `where` is 'file: [section]' for messages. Unknown keys and wrong types are errors;
    ints are accepted where floats are expected.
    """
    unknown = sorted(set(table) - set(spec))
    if unknown:
        raise ConfigError(f"{where}: unknown key {unknown[0]!r}; expected one of {sorted(spec)}")
    out = {}
    for key, (typ, default) in spec.items():
        if key not in table:
            if default is REQUIRED:
                raise ConfigError(f"{where}: missing key {key!r} ({typ.__name__})")
            out[key] = default
            continue
        value = table[key]
        if typ is float and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        if not isinstance(value, typ) or (typ is not bool and isinstance(value, bool)):
            raise ConfigError(f"{where}: key {key!r} must be {typ.__name__}, got {value!r}")
        out[key] = value
    return out


REQUIRED = object()
