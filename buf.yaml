# buf (tools/buf, pinned; `make lint` runs both checks) over the harvest.v1 contract in schemas/.
version: v2
modules:
  - path: schemas
lint:
  use:
    - STANDARD
  except:
    # harvest.v1 enum values carry shorter prefixes than buf's TYPE_NAME_ (OCCLUSION_LOW, not
    # OCCLUSION_LEVEL_LOW) and zero values named *_NONE where "none" is meaningful. Renaming them breaks
    # generated code and JSON; a harvest.v2 package would adopt the standard names.
    - ENUM_VALUE_PREFIX
    - ENUM_ZERO_VALUE_SUFFIX
breaking:
  # Against the last release's image (schemas/releases/): no field, enum value or type may change number,
  # type or JSON name. A change of meaning is a new field, recorded in CHANGELOG.md.
  use:
    - WIRE_JSON
