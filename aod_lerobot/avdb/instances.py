"""The AVDB instance id map (BigBIRD objects), exactly as the dataset's `instance_id_map.txt` spells it."""

from __future__ import annotations

from pathlib import Path

from aod_lerobot.avdb.errors import AVDBFormatError

# Spelling, including `spongebob_squarepants_fruit_snaks`, follows the released file: downstream
# code and users' annotations key on these strings, so they must not be "corrected".
AVDB_INSTANCES: dict[str, int] = {
    "background": 0,
    "advil_liqui_gels": 1,
    "aunt_jemima_original_syrup": 2,
    "bumblebee_albacore": 3,
    "cholula_chipotle_hot_sauce": 4,
    "coca_cola_glass_bottle": 5,
    "crest_complete_minty_fresh": 6,
    "crystal_hot_sauce": 7,
    "expo_marker_red": 8,
    "hersheys_bar": 9,
    "honey_bunches_of_oats_honey_roasted": 10,
    "honey_bunches_of_oats_with_almonds": 11,
    "hunts_sauce": 12,
    "listerine_green": 13,
    "mahatma_rice": 14,
    "nature_valley_granola_thins_dark_chocolate": 15,
    "nutrigrain_harvest_blueberry_bliss": 16,
    "pepto_bismol": 17,
    "pringles_bbq": 18,
    "progresso_new_england_clam_chowder": 19,
    "quaker_chewy_low_fat_chocolate_chunk": 20,
    "red_bull": 21,
    "softsoap_clear": 22,
    "softsoap_gold": 23,
    "softsoap_white": 24,
    "spongebob_squarepants_fruit_snaks": 25,
    "tapatio_hot_sauce": 26,
    "vo5_tea_therapy_healthful_green_tea_smoothing_shampoo": 27,
    "nature_valley_sweet_and_salty_nut_almond": 28,
    "nature_valley_sweet_and_salty_nut_cashew": 29,
    "nature_valley_sweet_and_salty_nut_peanut": 30,
    "nature_valley_sweet_and_salty_nut_roasted_mix_nut": 31,
    "paper_plate": 32,
    "red_cup": 33,
}

INSTANCE_MAP_FILE = "instance_id_map.txt"


def read_instance_map(path: str | Path) -> dict[str, int]:
    """Read `instance_id_map.txt` (one `name id` pair a line)."""
    path = Path(path)
    if not path.is_file():
        raise AVDBFormatError(path, "missing instance id map")
    mapping: dict[str, int] = {}
    for lineno, line in enumerate(path.read_text().splitlines(), start=1):
        if not line.strip():
            continue
        parts = line.split()
        if len(parts) != 2 or not parts[1].lstrip("-").isdigit():
            raise AVDBFormatError(path, f"line {lineno}: expected 'name id', got {line!r}", field="id")
        mapping[parts[0]] = int(parts[1])
    return mapping


def write_instance_map(path: str | Path, mapping: dict[str, int] | None = None) -> None:
    mapping = AVDB_INSTANCES if mapping is None else mapping
    lines = [f"{name} {idx}" for name, idx in sorted(mapping.items(), key=lambda kv: kv[1])]
    Path(path).write_text("\n".join(lines) + "\n")
