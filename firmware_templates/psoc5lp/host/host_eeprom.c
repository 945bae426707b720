/* host_eeprom.c - HOST stub of the PSoC 5LP EEPROM component API (see host_eeprom.h). */
#include "host_eeprom.h"

#include <stdio.h>
#include <string.h>

static uint8_t mem[CY_EEPROM_SIZE];
static char path_buf[1024];
static int32_t fail_after = -1;
static uint32_t rows_written;

/* Writes [address, address + n) through to the backing file (if any). */
static uint32_t persist(uint16_t address, uint16_t n)
{
    FILE *f;
    if (path_buf[0] == '\0') {
        return CYRET_SUCCESS;
    }
    f = fopen(path_buf, "r+b");
    if (f == NULL) {
        f = fopen(path_buf, "w+b");
        if (f == NULL) {
            return CYRET_UNKNOWN;
        }
        if (fwrite(mem, 1u, sizeof mem, f) != sizeof mem) {
            (void)fclose(f);
            return CYRET_UNKNOWN;
        }
    }
    if ((fseek(f, (long)address, SEEK_SET) != 0) || (fwrite(&mem[address], 1u, n, f) != n)) {
        (void)fclose(f);
        return CYRET_UNKNOWN;
    }
    return (fclose(f) == 0) ? CYRET_SUCCESS : CYRET_UNKNOWN;
}

void EEPROM_Start(void)
{
    FILE *f;
    memset(mem, 0, sizeof mem);
    if (path_buf[0] == '\0') {
        return;
    }
    f = fopen(path_buf, "rb");
    if (f != NULL) {
        size_t got = fread(mem, 1u, sizeof mem, f);
        (void)got;    /* a short file: the rest reads as erased */
        (void)fclose(f);
    }
}

void EEPROM_Stop(void)
{
}

uint8_t EEPROM_ReadByte(uint16_t address)
{
    return (address < CY_EEPROM_SIZE) ? mem[address] : 0u;
}

static int may_write(void)
{
    if (fail_after == 0) {
        return 0;
    }
    if (fail_after > 0) {
        fail_after--;
    }
    return 1;
}

uint32_t EEPROM_WriteByte(uint8_t dataByte, uint16_t address)
{
    if ((address >= CY_EEPROM_SIZE) || !may_write()) {
        return CYRET_UNKNOWN;
    }
    mem[address] = dataByte;
    return persist(address, 1u);
}

uint32_t EEPROM_Write(const uint8_t *rowData, uint8_t rowNumber)
{
    uint16_t address = (uint16_t)(rowNumber * CY_EEPROM_SIZEOF_ROW);
    if (((uint32_t)address + CY_EEPROM_SIZEOF_ROW > CY_EEPROM_SIZE) || !may_write()) {
        return CYRET_UNKNOWN;
    }
    memcpy(&mem[address], rowData, CY_EEPROM_SIZEOF_ROW);
    rows_written++;
    return persist(address, (uint16_t)CY_EEPROM_SIZEOF_ROW);
}

uint32_t EEPROM_EraseSector(uint8_t sectorNumber)
{
    /* 64 rows (1 KiB) per sector. */
    uint16_t address = (uint16_t)(sectorNumber * 64u * CY_EEPROM_SIZEOF_ROW);
    if ((uint32_t)address + 64u * CY_EEPROM_SIZEOF_ROW > CY_EEPROM_SIZE) {
        return CYRET_UNKNOWN;
    }
    memset(&mem[address], 0, 64u * CY_EEPROM_SIZEOF_ROW);
    return persist(address, (uint16_t)(64u * CY_EEPROM_SIZEOF_ROW));
}

uint32_t EEPROM_UpdateTemperature(void)
{
    return CYRET_SUCCESS;
}

int host_eeprom_set_path(const char *path)
{
    size_t n = (path == NULL) ? 0u : strlen(path);
    if (n >= sizeof path_buf) {
        return -1;
    }
    if (n > 0u) {
        memcpy(path_buf, path, n);
    }
    path_buf[n] = '\0';
    return 0;
}

void host_eeprom_fail_after(int32_t rows)
{
    fail_after = rows;
}

uint32_t host_eeprom_rows_written(void)
{
    return rows_written;
}

void host_eeprom_poke(uint16_t address, uint8_t value)
{
    if (address < CY_EEPROM_SIZE) {
        mem[address] = value;
        (void)persist(address, 1u);
    }
}
