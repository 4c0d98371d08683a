/* STM32H743ZI memory map (RM0433 section 2.3; the sizes are stm32-metapac's for this part).
 *
 * flash    0x0800_0000  2 MiB (two 1 MiB banks, contiguous): vectors, code, the int8 model
 * DTCM     0x2000_0000  128 KiB: cortex-m-rt's RAM: .data, .bss and the stack (zero wait
 *                       state; not reachable by DMA1/DMA2, so no frame lives here)
 * AXI SRAM 0x2400_0000  512 KiB: the matcher's arena (section .axisram)
 * SRAM1    0x3000_0000  128 KiB: frame buffer A (section .sram1, DMA-reachable)
 * SRAM2    0x3002_0000  128 KiB: frame buffer B (section .sram2, DMA-reachable)
 *
 * The three big sections are NOLOAD: cortex-m-rt does not zero them; main enables the SRAM1/2
 * clocks and zeroes them before use (src/memory.rs). scripts/size-report-h7.sh checks each
 * section against its bank.
 */
MEMORY
{
  FLASH   : ORIGIN = 0x08000000, LENGTH = 2048K
  RAM     : ORIGIN = 0x20000000, LENGTH = 128K
  AXISRAM : ORIGIN = 0x24000000, LENGTH = 512K
  SRAM1   : ORIGIN = 0x30000000, LENGTH = 128K
  SRAM2   : ORIGIN = 0x30020000, LENGTH = 128K
}

SECTIONS
{
  .axisram (NOLOAD) : ALIGN(32)
  {
    *(.axisram .axisram.*);
    . = ALIGN(32);
  } > AXISRAM

  .sram1 (NOLOAD) : ALIGN(32)
  {
    *(.sram1 .sram1.*);
    . = ALIGN(32);
  } > SRAM1

  .sram2 (NOLOAD) : ALIGN(32)
  {
    *(.sram2 .sram2.*);
    . = ALIGN(32);
  } > SRAM2
}
INSERT AFTER .bss;
