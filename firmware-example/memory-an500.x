/* QEMU mps2-an500 (Cortex-M7): 4 MiB ZBT SSRAM at 0 (code) and 4 MiB at 0x2000_0000 (data).
 * The product budgets (flash 1 MiB, RAM 768 KiB, budgets/firmware.toml) are checked by
 * scripts/size-report.sh, not by this map, so the emulator can also run larger experiments. */
MEMORY
{
  FLASH : ORIGIN = 0x00000000, LENGTH = 4M
  RAM   : ORIGIN = 0x20000000, LENGTH = 4M
}
